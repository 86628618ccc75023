"""engine.scene_file: the scene file (egoprimo-scene-v1): round trips, and every malformed field named."""

import json

import pytest

from engine.data.clip import SceneObject
from engine.errors import SceneFileError
from engine.scene import Room, Scene, Surface
from engine.scene_file import SCENE_FORMAT, read_scene_file, scene_from_dict, scene_to_dict, write_scene_file

SCENE = Scene(
    objects=(SceneObject("table", (2.0, 0.5, 0.375), size=(0.8, 1.2, 0.75), rgba=(0.5, 0.3, 0.2, 1.0)),
             SceneObject("ball", (1.4, -0.1, 0.11), size=(0.22, 0.22, 0.22), rgba=(0.9, 0.1, 0.1, 1.0)),
             SceneObject("box", (1.5, -1.0, 0.2), (0.9238795, 0.0, 0.0, 0.3826834), (0.4, 0.3, 0.4))),
    room=Room(size_m=(7.0, 9.0), center_xy=(0.5, 0.0), floor=Surface("checker", (0.6, 0.5, 0.4), noise=0.03)),
)


def _file(tmp_path, data) -> str:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(data))
    return path


def _valid() -> dict:
    return {"format": SCENE_FORMAT, "objects": [
        {"kind": "table", "pos": [2.0, 0.5, 0.375], "size": [0.8, 1.2, 0.75]},
        {"kind": "chair", "pos": [2.8, 0.5, 0.45], "size": [0.45, 0.45, 0.9]},
        {"kind": "ball", "pos": [1.4, 0.0, 0.11], "size": [0.22, 0.22, 0.22], "free": False},
    ]}


def test_a_scene_round_trips_through_its_file(tmp_path):
    path = write_scene_file(SCENE, tmp_path / "out" / "scene.json")
    back = read_scene_file(path)
    assert back.room == SCENE.room
    assert back.free == (False, True, True)  # balls and boxes free unless the file says
    for a, b in zip(back.objects, SCENE.objects):
        assert a.kind == b.kind and a.pos == b.pos and a.size == b.size and a.rgba == b.rgba
        assert a.quat_wxyz == pytest.approx(b.quat_wxyz, abs=1e-6)  # normalised on the way in
    assert scene_from_dict(scene_to_dict(back)) == back
    text = path.read_text()
    assert text.count("\n") < 30 and '"kind": "ball", "pos": [1.4, -0.1, 0.11]' in text  # an object a line


def test_optional_fields_take_their_defaults(tmp_path):
    scene = read_scene_file(_file(tmp_path, _valid()))
    assert scene.room == Room() and scene.free == (False, False, False)
    assert scene.objects[0].quat_wxyz == (1.0, 0.0, 0.0, 0.0) and scene.objects[0].rgba == (0.5, 0.5, 0.5, 1.0)
    assert read_scene_file(_file(tmp_path, {"format": SCENE_FORMAT, "objects": []})).objects == ()


def _broken(edit):
    data = _valid()
    edit(data)
    return data


@pytest.mark.parametrize("edit, field, message", [
    (lambda d: d["objects"][2].update(size=[1, -2]), "objects[2].size", "expected 3 positive numbers, got [1, -2]"),
    (lambda d: d["objects"][0].update(pos=[1, 2, "x"]), "objects[0].pos", 'expected 3 numbers (m), got [1, 2, "x"]'),
    (lambda d: d["objects"][1].update(kind="sofa"), "objects[1].kind", 'unknown kind "sofa"; the kinds are ball, box'),
    (lambda d: d["objects"][1].update(colour=[1, 0, 0]), "objects[1].colour",
     "unknown field; objects[1] takes kind, pos, quat_wxyz, size, rgba, free"),
    (lambda d: d["objects"][0].pop("size"), "objects[0].size", "missing"),
    (lambda d: d["objects"][0].update(quat_wxyz=[2, 0, 0, 0]), "objects[0].quat_wxyz",
     "expected a unit quaternion (w, x, y, z), got [2, 0, 0, 0] (norm 2)"),
    (lambda d: d["objects"][0].update(rgba=[1, 0, 0, 1.5]), "objects[0].rgba", "expected 4 numbers in [0, 1]"),
    (lambda d: d["objects"][0].update(free=True), "objects[0].free",
     "a table cannot be a free body; only ball and box objects can"),
    (lambda d: d["objects"][2].update(free="yes"), "objects[2].free", 'expected true or false, got "yes"'),
    (lambda d: d["objects"][2].update(pos=[9.0, 0.0, 0.11]), "objects[2].pos",
     "(9, 0) lies outside the room (x -4..4, y -4..4 m)"),
    (lambda d: d["objects"].append("ball"), "objects[3]", 'expected an object {"kind": ..., "pos": ..., "size": ...}'),
    (lambda d: d.update(objects={"a": 1}), "objects", "expected a list of objects"),
    (lambda d: d.pop("objects"), "objects", "missing: a list of objects"),
    (lambda d: d.update(lights=[]), "lights", "unknown field; a scene takes format, room, objects"),
    (lambda d: d.update(room={"size_m": [8, 0.2]}), "room.size_m", "expected 2 numbers > 0.5 (m), got [8, 0.2]"),
    (lambda d: d.update(room={"floor": {"builtin": "marble"}}), "room.floor.builtin",
     'expected one of checker, gradient, flat, got "marble"'),
    (lambda d: d.update(room={"walls": [{}, {}, {}]}), "room.walls", "expected 4 surfaces (wall_px, wall_nx"),
    (lambda d: d.update(room={"walls": [{}, {}, {"rgb1": [2, 0, 0]}, {}]}), "room.walls[2].rgb1",
     "expected 3 numbers in [0, 1], got [2, 0, 0]"),
    (lambda d: d.update(room={"ceiling": {"tile_m": 0}}), "room.ceiling.tile_m", "expected a positive number (m)"),
    (lambda d: d.update(room={"light_dir": [0, 0, 1]}), "room.light_dir", "the light must shine down (z < 0)"),
    (lambda d: d.update(room={"window": 1}), "room.window", "unknown field; room takes size_m, center_xy"),
    (lambda d: d.update(format="egoprimo-scene-v0"), "format", "is not a scene format this version reads"),
])
def test_each_malformed_field_is_named(tmp_path, edit, field, message):
    path = _file(tmp_path, _broken(edit))
    with pytest.raises(SceneFileError) as error:
        read_scene_file(path)
    assert str(error.value).startswith(f"{path}: field '{field}': ")
    assert message in str(error.value)


def test_a_missing_or_unreadable_file_is_named(tmp_path):
    with pytest.raises(SceneFileError, match=r"nope.json: field '<file>': no such file \(`egoprimo scene dump"):
        read_scene_file(tmp_path / "nope.json")
    (tmp_path / "cut.json").write_text('{"format": "egoprimo-scene-v1", "objects": [')
    with pytest.raises(SceneFileError, match=r"cut.json: field '<file>': is not valid JSON"):
        read_scene_file(tmp_path / "cut.json")
