"""robot.world: the live G1's world (--scene default | empty | seed:N | F.json), in the real
MuJoCo model: nothing on the robot's start footprint, the head camera sees the furniture and
the ball, the ball rolls and stops, the box is free, the table and chair stand."""

import json

import numpy as np
import pytest

from engine.data.clip import SceneObject
from engine.errors import SceneFileError
from engine.scene import Scene, import_mujoco
from engine.scene_file import SCENE_FORMAT, write_scene_file
from robot import g1
from robot.sim import SimulatedG1
from robot.world import (
    DEFAULT_BALL_AHEAD_M, START_FOOTPRINT_XY_M, SceneSpecError, check_clear_of_robot, default_scene,
    footprint_overlap_m, random_scene, resolve_scene,
)

mujoco = import_mujoco()


@pytest.fixture(scope="module")
def furnished():
    with SimulatedG1(default_scene(), realtime=False) as sim:
        yield sim


def _ball(sim) -> str:
    return next(name for name in sim.object_names if name.endswith("_ball"))


def _ball_pixels(image: np.ndarray) -> np.ndarray:
    """(H, W) bool: the default ball's red (the only saturated red in the default room)."""
    r, g, b = (image[..., k].astype(int) for k in range(3))
    return (r > 150) & (g < 80) & (b < 80)


def test_the_start_footprint_holds_the_standing_robot():
    with SimulatedG1(realtime=False) as sim:
        m, d = sim.model, sim.data
        corners = []
        for geom in range(m.ngeom):
            if m.geom_bodyid[geom] == 0:
                continue
            signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)])
            local = m.geom_aabb[geom, :3] + signs * m.geom_aabb[geom, 3:]  # (8, 3) the geom's bounding box
            corners.append(d.geom_xpos[geom] + local @ d.geom_xmat[geom].reshape(3, 3).T)
    corners = np.concatenate(corners)[:, :2]
    (x0, x1), (y0, y1) = START_FOOTPRINT_XY_M
    assert (corners.min(0) > (x0, y0)).all() and (corners.max(0) < (x1, y1)).all(), (corners.min(0), corners.max(0))


def test_the_default_room_is_furnished_and_clear_of_the_robot():
    scene = default_scene()
    assert [o.kind for o in scene.objects] == ["table", "chair", "box", "ball"]
    check_clear_of_robot(scene)
    ball = scene.objects[3]
    assert ball.size == (0.22, 0.22, 0.22) and ball.pos[0] == DEFAULT_BALL_AHEAD_M
    assert scene.room.floor.builtin == "checker" and scene.room.floor.noise > 0
    assert resolve_scene("default") == scene and resolve_scene("empty") == Scene()


def test_the_head_camera_sees_the_furniture_and_the_ball(furnished):
    furnished.reset()
    image = furnished.render_head_camera(128, 128)
    with SimulatedG1(realtime=False) as empty:
        bare = empty.render_head_camera(128, 128)
    changed = np.abs(image.astype(int) - bare.astype(int)).sum(axis=2) > 60  # (128, 128)
    assert changed.mean() > 0.05, f"only {changed.mean():.1%} of the frame differs from the empty room's"
    ball = _ball_pixels(image)
    rows, cols = np.nonzero(ball)
    # the ball lies on the floor 1.4 m ahead: seen whole, near the bottom of the frame, a little right of centre
    assert ball.sum() > 30, f"{ball.sum()} ball pixels"
    assert 95 < rows.mean() < 124 and rows.max() < 127 and 50 < cols.mean() < 80, (rows.mean(), cols.mean())
    assert not _ball_pixels(bare).any()


def test_the_ball_rolls_when_kicked_and_stops_within_a_few_metres(furnished):
    furnished.reset()
    ball = _ball(furnished)
    joint = mujoco.mj_name2id(furnished.model, mujoco.mjtObj.mjOBJ_JOINT, f"{ball}_free")
    dof, body = furnished.model.jnt_dofadr[joint], mujoco.mj_name2id(furnished.model, mujoco.mjtObj.mjOBJ_BODY, ball)
    assert furnished.model.body_mass[body] == pytest.approx(0.43)  # a size-5 football: 410-450 g
    furnished.data.qvel[dof + 1] = -2.0  # 2 m/s to the robot's right (-y), away from it and the furniture
    start = furnished.object_poses()[ball][:3].copy()
    path, spin = [], []
    for _ in range(30):  # 6 s
        furnished.step(100)
        path.append(furnished.object_poses()[ball][:3].copy())
        spin.append(furnished.data.qvel[dof + 3:dof + 6].copy())
    path, spin = np.array(path), np.array(spin)
    travelled = np.linalg.norm(path[-1, :2] - start[:2])
    assert 0.5 < travelled < 4.0, f"the ball went {travelled:.2f} m"  # 2.4 m
    assert abs(path[5, 2] - 0.11) < 0.005  # on the floor, not bouncing
    # rolling, not sliding: its spin matches its speed over the floor (v = w r) a second in
    speed = np.linalg.norm(path[6, :2] - path[4, :2]) / 0.4
    assert np.linalg.norm(spin[5]) * 0.11 == pytest.approx(speed, rel=0.15)
    assert np.linalg.norm(path[-1] - path[-6]) < 0.005, "still rolling after 5.5 s"  # it stops ~4.8 s in
    furnished.reset()
    np.testing.assert_allclose(furnished.object_poses()[ball], [*start, 1, 0, 0, 0], atol=1e-9)  # reset puts it back


def test_the_box_is_free_and_the_table_and_chair_stand(furnished):
    furnished.reset()
    names, _, qpos = g1.scene_object_indices(furnished.model, furnished.scene)
    assert names == furnished.object_names == ("obj0_table", "obj1_chair", "obj2_box", "obj3_ball")
    assert qpos[0] == qpos[1] == -1 and qpos[2] >= 0 and qpos[3] >= 0  # the table and chair static
    joint = mujoco.mj_name2id(furnished.model, mujoco.mjtObj.mjOBJ_JOINT, "obj2_box_free")
    dof = furnished.model.jnt_dofadr[joint]
    furnished.data.qvel[dof + 2] = 2.0  # thrown up: it flies and lands
    before = furnished.object_poses()
    furnished.step(100)
    after = furnished.object_poses()
    assert after["obj2_box"][2] > before["obj2_box"][2] + 0.1
    np.testing.assert_array_equal(after["obj0_table"], before["obj0_table"])
    furnished.step(500)
    assert furnished.object_poses()["obj2_box"][2] == pytest.approx(0.175, abs=0.01)  # back on the floor


def test_seed_rooms_are_random_deterministic_and_clear_of_the_robot():
    rooms = [random_scene(seed) for seed in range(12)]
    assert random_scene(3) == rooms[3] and resolve_scene("seed:3") == rooms[3]
    assert len({r.room.floor.rgb1 for r in rooms}) == 12
    for scene in rooms:
        check_clear_of_robot(scene)
        ball = scene.objects[0]
        assert ball.kind == "ball" and 1.4 <= ball.pos[0] <= 1.8 and abs(ball.pos[1]) <= 0.35
        assert len(scene.objects) >= 2 and all(scene.room.contains_xy(o.pos[:2]) for o in scene.objects)


def test_a_seed_room_shows_its_ball_to_the_head_camera():
    scene = random_scene(5)
    with SimulatedG1(scene, realtime=False) as sim:
        image = sim.render_head_camera(128, 128)
        geom = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, "obj0_ball_ball")
        colour = np.round(255 * sim.model.geom_rgba[geom, :3]).astype(int)
    close = np.abs(image.astype(int) - colour).max(axis=2) < 50  # lit and shaded: near its colour
    assert close[90:].sum() > 15, f"{close[90:].sum()} pixels of the ball's colour in the bottom rows"


def test_an_object_on_the_robots_footprint_is_refused_with_its_name_and_the_overlap(tmp_path):
    scene = Scene(objects=(SceneObject("ball", (1.4, 0.0, 0.11), size=(0.22,) * 3),
                           SceneObject("box", (0.4, 0.0, 0.2), size=(0.4, 0.4, 0.4))))
    path = write_scene_file(scene, tmp_path / "in_the_way.json")
    with pytest.raises(SceneFileError) as error:
        resolve_scene(str(path))
    message = str(error.value)
    assert message.startswith(f"{path}: field 'objects[1]': the box obj1_box at (0.4, 0) overlaps the robot's "
                              "start footprint (x -0.15..0.32 m, y -0.32..0.32 m")
    assert "by 12 cm; move it at least that far" in message  # 0.32 - (0.4 - 0.2)
    assert footprint_overlap_m(SceneObject("box", (0.53, 0.0, 0.2), size=(0.4, 0.4, 0.4))) == 0.0
    turned = SceneObject("box", (0.6, 0.0, 0.2), (np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)), size=(0.4, 0.4, 0.4))
    assert footprint_overlap_m(turned) == pytest.approx(0.32 - (0.6 - 0.2 * np.sqrt(2)), abs=1e-6)  # a corner ahead


def test_specs_that_are_not_scenes_are_refused(tmp_path):
    with pytest.raises(SceneSpecError, match=r"--scene 'kitchen': expected default \| empty \| seed:N \| F.json"):
        resolve_scene("kitchen")
    with pytest.raises(SceneSpecError, match="seed:N takes a whole number N"):
        resolve_scene("seed:two")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": SCENE_FORMAT, "objects": [{"kind": "ball", "pos": [2, 0, 0.1],
                                                                    "size": [1, -2]}]}))
    with pytest.raises(SceneFileError, match=r"field 'objects\[0\].size': expected 3 positive numbers, got \[1, -2\]"):
        resolve_scene(str(bad))


def test_a_scene_file_says_which_objects_are_free(tmp_path):
    path = tmp_path / "pinned.json"
    path.write_text(json.dumps({"format": SCENE_FORMAT, "objects": [
        {"kind": "ball", "pos": [1.5, 0.0, 0.11], "size": [0.22, 0.22, 0.22], "free": False},
        {"kind": "box", "pos": [1.5, -1.0, 0.2], "size": [0.4, 0.4, 0.4]}]}))
    scene = resolve_scene(str(path))
    model = g1.build_g1_model(scene)
    names, _, qpos = g1.scene_object_indices(model, scene)
    assert names == ("obj0_ball", "obj1_box") and qpos[0] == -1 and qpos[1] >= 0
