"""engine.scene: the scene data and the one MuJoCo world builder."""

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest

from engine import rotations as rot
from engine.data.clip import SceneObject
from engine.scene import (
    BALL_FRICTION, CHAIR_SEAT_FRACTION, FREE_BODY_MASS_KG, OBJECT_KINDS, Room, Scene, Surface, WALL_NAMES, build_model,
    build_scene_xml, build_spec, object_parts, random_room, seat_height_m, shelf_board_heights_m,
    table_top_height_m,
)

YAW_90 = (float(np.cos(np.pi / 4)), 0.0, 0.0, float(np.sin(np.pi / 4)))
OBJECTS = {
    "ball": SceneObject("ball", (1.0, 0.5, 0.11), size=(0.22, 0.22, 0.22), rgba=(1, 0, 0, 1)),
    "box": SceneObject("box", (1.0, -0.5, 0.15), size=(0.3, 0.4, 0.3), rgba=(0.8, 0.6, 0.3, 1)),
    "table": SceneObject("table", (2.0, 0.0, 0.375), size=(0.8, 1.2, 0.75), rgba=(0.5, 0.35, 0.2, 1)),
    "shelf": SceneObject("shelf", (2.5, 1.5, 0.9), YAW_90, size=(0.35, 1.0, 1.8), rgba=(0.9, 0.9, 0.85, 1)),
    "chair": SceneObject("chair", (1.5, -1.5, 0.45), YAW_90, size=(0.45, 0.45, 0.9), rgba=(0.2, 0.4, 0.7, 1)),
}


def geom_names(model) -> list[str]:
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(model.ngeom)]


def geoms_of(model, prefix):
    return [g for g, name in enumerate(geom_names(model)) if name.startswith(prefix)]


def compiled(scene, **kwargs):
    model = build_model(scene, **kwargs)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


@pytest.mark.parametrize("kind", OBJECT_KINDS)
def test_every_kind_builds_a_loadable_static_model(kind):
    model, data = compiled(Scene([OBJECTS[kind]]))
    parts = geoms_of(model, f"obj0_{kind}_")
    assert len(parts) == len(object_parts(OBJECTS[kind])) >= 1
    assert model.njnt == 0 and model.nq == 0  # static: welded to the world
    assert np.allclose(model.geom_rgba[parts[0]][3], 1.0)


def test_parts_fill_exactly_the_object_size():
    for kind, obj in OBJECTS.items():
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for part in object_parts(obj):
            half = np.array(part.half * 3 if part.type == "sphere" else part.half)
            lo, hi = np.minimum(lo, np.subtract(part.pos, half)), np.maximum(hi, np.add(part.pos, half))
        assert np.allclose(lo, -np.array(obj.size) / 2) and np.allclose(hi, np.array(obj.size) / 2), kind


def test_balls_and_boxes_can_be_free_bodies_that_fall_and_rest():
    ball = SceneObject("ball", (1.0, 0.0, 0.6), size=(0.22,) * 3)
    box = SceneObject("box", (0.0, 1.0, 0.5), size=(0.3, 0.3, 0.2))
    table = OBJECTS["table"]
    model, data = compiled(Scene([ball, box, table]), free_kinds=("ball", "box"))
    assert model.njnt == 2 and model.nq == 14  # two free joints; the table stays static
    ball_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "obj0_ball")
    assert model.body_mass[ball_body] == pytest.approx(FREE_BODY_MASS_KG["ball"])
    for _ in range(int(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert data.xpos[ball_body][2] == pytest.approx(0.11, abs=0.01)
    box_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "obj1_box")
    assert data.xpos[box_body][2] == pytest.approx(0.10, abs=0.01)


def test_a_scene_says_object_by_object_which_are_free():
    ball, box = OBJECTS["ball"], OBJECTS["box"]
    model, _ = compiled(Scene([ball, box, OBJECTS["table"]], free=(False, True, False)), free_kinds=("ball", "box"))
    assert model.njnt == 1 and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "obj1_box_free") >= 0
    assert Scene([ball, box]).free_flags(("ball",)) == (True, False)
    with pytest.raises(ValueError, match=r"scene object 1 \('table'\) cannot be a free body"):
        Scene([ball, OBJECTS["table"]], free=(True, True))
    with pytest.raises(ValueError, match=r"one bool per object \(2\), got 1"):
        Scene([ball, box], free=(True,))


def test_a_free_ball_is_a_football_that_rolls():
    ball = SceneObject("ball", (0.0, 0.0, 0.11), size=(0.22,) * 3)
    model, data = compiled(Scene([ball]), free_kinds=("ball",))
    geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "obj0_ball_ball")
    assert model.geom_condim[geom] == 6 and tuple(model.geom_friction[geom]) == pytest.approx(BALL_FRICTION)
    assert 0.41 <= model.body_mass[model.geom_bodyid[geom]] <= 0.45  # size 5: 410-450 g
    data.qvel[0] = 2.0
    for _ in range(int(6.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert 1.5 < data.qpos[0] < 3.5 and np.abs(data.qvel[:3]).max() < 0.005  # rolled ~2.4 m and stopped


def test_only_balls_and_boxes_may_be_free():
    with pytest.raises(ValueError, match=r"\['table'\] cannot be free bodies; only \('ball', 'box'\)"):
        build_scene_xml(Scene([OBJECTS["table"]]), free_kinds=("table",))


@pytest.mark.parametrize("seed", range(25))
def test_random_rooms_build_with_every_kind(seed):
    room = random_room(np.random.default_rng(seed))
    model, _ = compiled(Scene(list(OBJECTS.values()), room))
    assert 6.0 <= room.size_m[0] <= 10.0 and 2.5 <= room.wall_height_m <= 3.2
    assert model.ntex == 6 and model.nmat == 6  # floor, ceiling, 4 walls


def test_random_rooms_vary_and_are_deterministic():
    rooms = [random_room(np.random.default_rng(s)) for s in range(40)]
    assert random_room(np.random.default_rng(3)) == rooms[3]
    assert {r.floor.builtin for r in rooms} == {"checker", "gradient", "flat"}
    assert {w.builtin for r in rooms for w in r.walls} == {"checker", "gradient", "flat"}
    assert len({r.floor.rgb1 for r in rooms}) == 40


def test_room_round_trips_through_json():
    room = random_room(np.random.default_rng(7), center_xy=(1.0, -2.0))
    assert Room.from_dict(json.loads(json.dumps(room.to_dict()))) == room
    with pytest.raises(ValueError, match="unknown fields \\['colour'\\]"):
        Room.from_dict({"colour": 1})


def test_table_top_height_as_documented():
    for quat in ((1.0, 0.0, 0.0, 0.0), YAW_90):
        table = SceneObject("table", (2.0, 0.0, 0.375), quat, size=(0.8, 1.2, 0.75))
        model, data = compiled(Scene([table]))
        top = geoms_of(model, "obj0_table_top")[0]
        assert data.geom_xpos[top][2] + model.geom_size[top][2] == pytest.approx(0.75)
        assert table_top_height_m(table) == pytest.approx(table.pos[2] + table.size[2] / 2)
        legs = geoms_of(model, "obj0_table_leg")
        assert len(legs) == 4
        assert all(data.geom_xpos[g][2] - model.geom_size[g][2] == pytest.approx(0.0, abs=1e-9) for g in legs)


def test_chair_seat_height_and_backrest_as_documented():
    chair = OBJECTS["chair"]  # yawed 90 degrees: its front (+x) faces world +y
    model, data = compiled(Scene([chair]))
    seat = geoms_of(model, "obj0_chair_seat")[0]
    expected = chair.pos[2] - chair.size[2] / 2 + CHAIR_SEAT_FRACTION * chair.size[2]
    assert seat_height_m(chair) == pytest.approx(expected) == pytest.approx(0.45)
    assert data.geom_xpos[seat][2] + model.geom_size[seat][2] == pytest.approx(expected)
    back = geoms_of(model, "obj0_chair_back")[0]
    assert data.geom_xpos[back][1] < chair.pos[1] - 0.15  # behind the sitter, who faces world +y
    assert data.geom_xpos[back][2] + model.geom_size[back][2] == pytest.approx(0.9)
    with pytest.raises(ValueError, match="seat_height_m needs a chair, got a 'table'"):
        seat_height_m(OBJECTS["table"])


def test_shelf_board_heights_match_the_geoms():
    shelf = OBJECTS["shelf"]
    model, data = compiled(Scene([shelf]))
    boards = geoms_of(model, "obj0_shelf_board")
    tops = sorted(data.geom_xpos[g][2] + model.geom_size[g][2] for g in boards)
    assert len(boards) >= 2 and np.allclose(tops, shelf_board_heights_m(shelf))
    assert tops[-1] == pytest.approx(shelf.size[2])


def test_shadows_are_off_and_walls_face_into_the_room():
    room = Room(center_xy=(1.0, 2.0))
    model, data = compiled(Scene([], room))
    assert model.vis.quality.shadowsize == 0 and not model.light_castshadow.any()
    centre = np.array([1.0, 2.0, 1.0])
    for name in WALL_NAMES + ("ceiling", "floor"):
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        normal = data.geom_xmat[g].reshape(3, 3)[:, 2]
        assert normal @ (centre - data.geom_xpos[g]) > 0, name
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert data.geom_xpos[floor][2] == 0.0


def test_other_modules_can_add_bodies_by_xml_or_spec():
    extra = '<body name="robot" pos="0 0 1"><freejoint/><geom type="sphere" size="0.1" material="mat_red"/></body>'
    model = build_model(Scene([OBJECTS["ball"]]), extra_bodies_xml=extra,
                        extra_assets_xml='<material name="mat_red" rgba="1 0 0 1"/>')
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot") > 0 and model.nq == 7
    spec = build_spec(Scene([OBJECTS["table"]]))
    body = spec.worldbody.add_body(name="added", pos=[0, 0, 1])
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.1])
    assert mujoco.mj_name2id(spec.compile(), mujoco.mjtObj.mjOBJ_BODY, "added") > 0
    with pytest.raises(ValueError, match="MuJoCo refused the scene's MJCF"):
        build_model(Scene([]), extra_bodies_xml="<body><geom type='nope'/></body>")


@pytest.mark.parametrize("obj, message", [
    (SceneObject("lamp", (0, 0, 1)), "unknown kind; the scene builder makes ball, box, table, shelf, chair"),
    (SceneObject("box", (0, 0, 1), size=(0.1, 0.0, 0.1)), "size must be three positive extents"),
    (SceneObject("box", (0, 0, 1), quat_wxyz=(1, 1, 0, 0)), "quat_wxyz must be a unit quaternion"),
    (SceneObject("box", (0, 0, 1), rgba=(2, 0, 0, 1)), "rgba must be four numbers in"),
])
def test_bad_objects_are_refused_with_a_clear_message(obj, message):
    with pytest.raises(ValueError, match="scene object 0") as info:
        Scene([obj])
    assert message in str(info.value)


def test_bad_surfaces_are_refused():
    with pytest.raises(ValueError, match="builtin must be one of"):
        Surface("marble")
    with pytest.raises(ValueError, match="light_dir must point down"):
        Room(light_dir=(0, 0, 1))


def test_object_pose_is_applied():
    box = SceneObject("box", (1.0, 2.0, 0.25), YAW_90, size=(0.6, 0.2, 0.5))
    model, data = compiled(Scene([box]))
    g = geoms_of(model, "obj0_box")[0]
    assert np.allclose(data.geom_xpos[g], box.pos)
    assert np.allclose(data.geom_xmat[g].reshape(3, 3), rot.quat_wxyz_to_matrix(np.array(YAW_90)))
