"""`egoprimo scene dump` and `egoprimo scene check`: the worlds `egoprimo run --scene` takes.

dump writes a --scene SPEC's world as a scene file (engine.scene_file) to edit; check
reads a SPEC as `run` would (the format, the robot's start footprint) and lists its objects.
"""

from __future__ import annotations

from pathlib import Path

from engine.errors import SceneFileError


def scene_dump_command(spec: str, out: Path) -> int:
    from engine.scene_file import write_scene_file
    from robot.world import describe_scene, resolve_scene

    if Path(out).suffix != ".json":
        raise SceneFileError(out, "<file>", "a scene file ends in .json (run --scene reads F.json)")
    scene = resolve_scene(spec)
    written = write_scene_file(scene, out)
    print(f"wrote {written}: --scene {spec}, {describe_scene(scene)}")
    return 0


def scene_check_command(spec: str) -> int:
    from engine.scene import FREE_KINDS_ALLOWED, object_body_name
    from robot.world import resolve_scene

    scene = resolve_scene(spec)
    room = scene.room
    print(f"--scene {spec}: a room of {room.size_m[0]:.2f} x {room.size_m[1]:.2f} m centred at ({room.center_xy[0]:.2f}, "
          f"{room.center_xy[1]:.2f}), walls {room.wall_height_m:.2f} m high, floor {room.floor.builtin}; "
          f"{len(scene.objects)} objects, none on the robot's start footprint")
    for i, (obj, free) in enumerate(zip(scene.objects, scene.free_flags(FREE_KINDS_ALLOWED))):
        pos = ", ".join(f"{v:.2f}" for v in obj.pos)
        size = " x ".join(f"{v:.2f}" for v in obj.size)
        print(f"  {object_body_name(i, obj):<12} {'free' if free else 'static':<6} at ({pos}) m, {size} m")
    return 0
