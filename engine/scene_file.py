"""The scene file: an `engine.scene.Scene` as JSON (`egoprimo-scene-v1`).

`egoprimo run --scene F.json` reads one, `egoprimo scene dump SPEC --out F.json` writes
one to start from, and session recordings carry one (app.recording, /scene/description).
World z up, meters, quaternions w x y z, colours in [0, 1]:

    {
      "format": "egoprimo-scene-v1",
      "room": {                                  # optional; every field optional (engine.scene.Room)
        "size_m": [8.0, 8.0],                    # x, y full extent of the walls' rectangle
        "center_xy": [0.0, 0.0],
        "wall_height_m": 2.8,
        "floor":   {"builtin": "checker", "rgb1": [0.55, 0.45, 0.35], "rgb2": [0.45, 0.35, 0.27],
                    "tile_m": 1.0, "noise": 0.03},  # builtin: checker | gradient | flat
        "walls":   [{...}, {...}, {...}, {...}], # the walls at +x, -x, +y, -y, each a surface as floor
        "ceiling": {...},
        "light_dir": [0.3, 0.2, -1.0], "light_rgb": [0.6, 0.6, 0.6],
        "ambient_rgb": [0.3, 0.3, 0.3], "headlight_rgb": [0.25, 0.25, 0.25]
      },
      "objects": [                               # may be empty
        {"kind": "ball",                         # ball | box | table | shelf | chair
         "pos": [1.4, -0.1, 0.11],               # centre of its bounding box, m
         "quat_wxyz": [1, 0, 0, 0],              # optional, default upright facing +x
         "size": [0.22, 0.22, 0.22],             # full extent, m (a ball: its diameter)
         "rgba": [0.95, 0.95, 0.9, 1.0],         # optional, default grey
         "free": true}                           # optional: a free body (default: balls and boxes)
      ]
    }

Only balls and boxes can be free. A file that breaks the format is refused with a
`SceneFileError` naming the file and the field, e.g. `field 'objects[2].size': expected 3
positive numbers, got [1, -2]`; unknown kinds and unknown fields are refused, and so is
an object whose centre lies outside the room. Objects are named `obj{i}_{kind}` by their
place in the list (engine.scene.object_body_name).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from engine.data.clip import SceneObject
from engine.errors import SceneFileError
from engine.scene import FREE_KINDS_ALLOWED, OBJECT_KINDS, TEXTURE_BUILTINS, WALL_NAMES, Room, Scene, Surface
from engine.versioned import read_versioned_json

SCENE_FORMAT = "egoprimo-scene-v1"
OBJECT_FIELDS: tuple[str, ...] = ("kind", "pos", "quat_wxyz", "size", "rgba", "free")
_REQUIRED_OBJECT_FIELDS = ("kind", "pos", "size")
_ROOM_FIELDS = tuple(f.name for f in dataclasses.fields(Room))
_SURFACE_FIELDS = tuple(f.name for f in dataclasses.fields(Surface))
DUMP_HINT = "`egoprimo scene dump default --out F.json` writes one to start from"


# ----------------------------------------------------------------------------- writing


def scene_to_dict(scene: Scene) -> dict:
    """The scene as the file's JSON object (every object's `free` written out: engine.scene's
    `free_flags` with balls and boxes free where the scene does not say)."""
    free = scene.free_flags(FREE_KINDS_ALLOWED)
    objects = [{"kind": o.kind, "pos": _floats(o.pos), "quat_wxyz": _floats(o.quat_wxyz), "size": _floats(o.size),
                "rgba": _floats(o.rgba), "free": bool(f)} for o, f in zip(scene.objects, free)]
    room = json.loads(json.dumps(scene.room.to_dict()))  # tuples as lists
    return {"format": SCENE_FORMAT, "room": room, "objects": objects}


def _floats(values) -> list[float]:
    return [float(v) for v in values]


def scene_to_json(scene: Scene) -> str:
    """The file's text: the room's fields one a line, each surface and each object on one line."""
    data = scene_to_dict(scene)
    one_line = lambda value: json.dumps(value, separators=(", ", ": "))  # noqa: E731
    room = data["room"]
    room_lines = []
    for key, value in room.items():
        if key == "walls":
            walls = ",\n".join(f"      {one_line(w)}" for w in value)
            room_lines.append(f'    "walls": [\n{walls}\n    ]')
        else:
            room_lines.append(f"    {json.dumps(key)}: {one_line(value)}")
    objects = ",\n".join(f"    {one_line(o)}" for o in data["objects"])
    return (f'{{\n  "format": {json.dumps(SCENE_FORMAT)},\n  "room": {{\n' + ",\n".join(room_lines) + "\n  },\n"
            + (f'  "objects": [\n{objects}\n  ]\n}}\n' if objects else '  "objects": []\n}\n'))


def write_scene_file(scene: Scene, path: str | Path) -> Path:
    """Write the scene file; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(scene_to_json(scene))
    return path


# ----------------------------------------------------------------------------- reading


def read_scene_file(path: str | Path) -> Scene:
    """The scene in a file; SceneFileError naming the file and the field if it breaks the format."""
    path = Path(path)
    data = read_versioned_json(path, "scene", SCENE_FORMAT, SceneFileError, f"no such file ({DUMP_HINT})")
    return scene_from_dict(data, path)


def scene_from_dict(data: dict, path: str | Path | None = None) -> Scene:
    """Inverse of `scene_to_dict` (`path` names the source in errors); a "format" key, where
    present, must be SCENE_FORMAT."""
    reader = _Reader(path)
    if not isinstance(data, dict):
        reader.fail("<file>", f"expected a JSON object, got {_shown(data)}")
    if "format" in data and data["format"] != SCENE_FORMAT:
        reader.fail("format", f"{_shown(data['format'])} is not a scene format this version reads ({SCENE_FORMAT})")
    reader.known(data, ("format", "room", "objects"), "")
    room = reader.room(data["room"], "room") if "room" in data else Room()
    if "objects" not in data:
        reader.fail("objects", "missing: a list of objects (it may be empty)")
    if not isinstance(data["objects"], list):
        reader.fail("objects", f"expected a list of objects, got {_shown(data['objects'])}")
    objects, free = [], []
    for i, item in enumerate(data["objects"]):
        obj, is_free = reader.object(item, f"objects[{i}]")
        if not room.contains_xy(obj.pos[:2]):
            lo = [c - s / 2 for c, s in zip(room.center_xy, room.size_m)]
            hi = [c + s / 2 for c, s in zip(room.center_xy, room.size_m)]
            reader.fail(f"objects[{i}].pos", f"({obj.pos[0]:g}, {obj.pos[1]:g}) lies outside the room (x {lo[0]:g}.."
                                             f"{hi[0]:g}, y {lo[1]:g}..{hi[1]:g} m)")
        objects.append(obj)
        free.append(is_free)
    return Scene(objects=tuple(objects), room=room, free=tuple(free))


def _shown(value) -> str:
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


class _Reader:
    """Checks one scene's JSON, field by field; `fail` raises SceneFileError(path, field, problem)."""

    def __init__(self, path):
        self.path = path

    def fail(self, where: str, problem: str):
        raise SceneFileError(self.path, where, problem)

    def known(self, data: dict, fields: tuple[str, ...], where: str) -> None:
        unknown = [k for k in data if k not in fields]
        if unknown:
            name = f"{where}.{unknown[0]}" if where else str(unknown[0])
            self.fail(name, f"unknown field; {where or 'a scene'} takes {', '.join(fields)}")

    def numbers(self, value, n: int, where: str, what: str = "numbers", test=lambda v: True) -> tuple[float, ...]:
        ok = (isinstance(value, (list, tuple)) and len(value) == n
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and test(v)
                      for v in value))
        if not ok:
            self.fail(where, f"expected {n} {what}, got {_shown(value)}")
        return tuple(float(v) for v in value)

    def number(self, value, where: str, what: str, test) -> float:
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                and test(value)):
            self.fail(where, f"expected {what}, got {_shown(value)}")
        return float(value)

    def colour(self, value, n: int, where: str) -> tuple[float, ...]:
        return self.numbers(value, n, where, "numbers in [0, 1]", lambda v: 0.0 <= v <= 1.0)

    def object(self, item, where: str) -> tuple[SceneObject, bool]:
        if not isinstance(item, dict):
            self.fail(where, f"expected an object {{\"kind\": ..., \"pos\": ..., \"size\": ...}}, got {_shown(item)}")
        self.known(item, OBJECT_FIELDS, where)
        for name in _REQUIRED_OBJECT_FIELDS:
            if name not in item:
                self.fail(f"{where}.{name}", "missing")
        kind = item["kind"]
        if kind not in OBJECT_KINDS:
            self.fail(f"{where}.kind", f"unknown kind {_shown(kind)}; the kinds are {', '.join(OBJECT_KINDS)}")
        pos = self.numbers(item["pos"], 3, f"{where}.pos", "numbers (m)")
        size = self.numbers(item["size"], 3, f"{where}.size", "positive numbers", lambda v: v > 0)
        quat = (1.0, 0.0, 0.0, 0.0)
        if "quat_wxyz" in item:
            quat = self.numbers(item["quat_wxyz"], 4, f"{where}.quat_wxyz", "numbers (w, x, y, z)")
            norm = math.sqrt(sum(q * q for q in quat))
            if abs(norm - 1.0) > 1e-2:
                self.fail(f"{where}.quat_wxyz", f"expected a unit quaternion (w, x, y, z), got {_shown(item['quat_wxyz'])} "
                                                f"(norm {norm:.3g})")
            if abs(norm - 1.0) > 1e-12:
                quat = tuple(q / norm for q in quat)
        rgba = self.colour(item["rgba"], 4, f"{where}.rgba") if "rgba" in item else SceneObject(kind, pos).rgba
        free = kind in FREE_KINDS_ALLOWED
        if "free" in item:
            if not isinstance(item["free"], bool):
                self.fail(f"{where}.free", f"expected true or false, got {_shown(item['free'])}")
            free = item["free"]
            if free and kind not in FREE_KINDS_ALLOWED:
                self.fail(f"{where}.free", f"a {kind} cannot be a free body; only {' and '.join(FREE_KINDS_ALLOWED)} "
                                           "objects can")
        return SceneObject(kind, pos, quat, size, rgba), free

    def surface(self, item, where: str) -> Surface:
        if not isinstance(item, dict):
            self.fail(where, f"expected a surface {{\"builtin\": ..., \"rgb1\": ...}}, got {_shown(item)}")
        self.known(item, _SURFACE_FIELDS, where)
        values = {}
        if "builtin" in item:
            if item["builtin"] not in TEXTURE_BUILTINS:
                self.fail(f"{where}.builtin", f"expected one of {', '.join(TEXTURE_BUILTINS)}, got {_shown(item['builtin'])}")
            values["builtin"] = item["builtin"]
        for name in ("rgb1", "rgb2"):
            if name in item:
                values[name] = self.colour(item[name], 3, f"{where}.{name}")
        if "tile_m" in item:
            values["tile_m"] = self.number(item["tile_m"], f"{where}.tile_m", "a positive number (m)", lambda v: v > 0)
        if "noise" in item:
            values["noise"] = self.number(item["noise"], f"{where}.noise", "a fraction in [0, 1]",
                                          lambda v: 0.0 <= v <= 1.0)
        return Surface(**values)

    def room(self, item, where: str) -> Room:
        if not isinstance(item, dict):
            self.fail(where, f"expected a room {{\"size_m\": ..., \"floor\": ...}}, got {_shown(item)}")
        self.known(item, _ROOM_FIELDS, where)
        values = {}
        if "size_m" in item:
            values["size_m"] = self.numbers(item["size_m"], 2, f"{where}.size_m", "numbers > 0.5 (m)", lambda v: v > 0.5)
        if "center_xy" in item:
            values["center_xy"] = self.numbers(item["center_xy"], 2, f"{where}.center_xy", "numbers (m)")
        if "wall_height_m" in item:
            values["wall_height_m"] = self.number(item["wall_height_m"], f"{where}.wall_height_m", "a number > 0.5 (m)",
                                                  lambda v: v > 0.5)
        for name in ("floor", "ceiling"):
            if name in item:
                values[name] = self.surface(item[name], f"{where}.{name}")
        if "walls" in item:
            walls = item["walls"]
            if not isinstance(walls, (list, tuple)) or len(walls) != 4:
                self.fail(f"{where}.walls", f"expected 4 surfaces ({', '.join(WALL_NAMES)}), got {_shown(walls)}")
            values["walls"] = tuple(self.surface(w, f"{where}.walls[{k}]") for k, w in enumerate(walls))
        if "light_dir" in item:
            light = self.numbers(item["light_dir"], 3, f"{where}.light_dir", "numbers")
            if light[2] >= 0:
                self.fail(f"{where}.light_dir", f"the light must shine down (z < 0), got {_shown(item['light_dir'])}")
            values["light_dir"] = light
        for name in ("light_rgb", "ambient_rgb", "headlight_rgb"):
            if name in item:
                values[name] = self.colour(item[name], 3, f"{where}.{name}")
        return Room(**values)
