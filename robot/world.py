"""The world the live G1 stands in: `egoprimo run --scene SPEC`.

SPEC is one of
- `default`: a furnished room (`default_scene`): a wooden checker floor, papered walls, a
  table with a chair at it, a box, and a football 1.4 m ahead of the robot, where the
  head camera sees it;
- `empty`: the bare room (`engine.scene.Scene()`);
- `seed:N`: a random room of the synthetic world (`random_scene`): its textures and
  lighting, its distractor objects, and a ball ahead; the same N, the same room;
- `F.json`: a scene file (`engine.scene_file`, format `egoprimo-scene-v1`).

The robot starts at the origin facing +x (robot.g1's `stand` keyframe). Nothing may stand
on its start footprint (`START_FOOTPRINT_XY_M`): `check_clear_of_robot` refuses an
object that does, naming it and by how much it overlaps. Balls and boxes are free bodies
(a scene file may say otherwise object by object); tables, chairs and shelves are static.

Why the ball is at 1.4 m: the head camera is 1.25 m above the floor at x = 0.08 m, looking
straight ahead with a 90-degree field of view (robot.g1), so it sees the floor only from
1.34 m ahead of the pelvis on; a football (0.22 m) nearer than ~1.25 m is under its view
when the robot stands up straight. At 1.4 m it is seen whole, in the bottom rows of the
image, and still within the synthetic world's kicks (balls 0.5-1.4 m ahead).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from engine import rotations as rot
from engine.data.clip import SceneObject
from engine.errors import EgoPriMoError, SceneFileError
from engine.scene import FREE_KINDS_ALLOWED, Room, Scene, Surface, object_body_name

SCENE_SPECS = "default | empty | seed:N | F.json"
# x and y ranges (m, world) the standing G1 covers at the start: the bounding boxes of its geoms at
# the `stand` keyframe (x -0.09..0.27, y -0.28..0.28; a test checks) with a few centimetres to spare
START_FOOTPRINT_XY_M: tuple[tuple[float, float], tuple[float, float]] = ((-0.15, 0.32), (-0.32, 0.32))
FOOTBALL_DIAMETER_M = 0.22  # size 5
DEFAULT_BALL_AHEAD_M = 1.4  # see the module doc


class SceneSpecError(EgoPriMoError, ValueError):
    """A --scene that is not one of SCENE_SPECS."""


def _yaw(deg: float) -> tuple[float, float, float, float]:
    return tuple(float(v) for v in rot.axis_angle_to_quat_wxyz(np.array([0.0, 0.0, math.radians(deg)])))


def default_room() -> Room:
    """An 8 x 8 m room: a light oak checker floor in 0.5 m tiles, warm papered walls (a
    blue-grey one ahead of the robot), a white ceiling."""
    wall = Surface("checker", (0.86, 0.82, 0.74), (0.82, 0.78, 0.70), tile_m=0.4, noise=0.02)
    ahead = Surface("gradient", (0.62, 0.68, 0.76), (0.50, 0.56, 0.66), tile_m=2.8, noise=0.02)
    return Room(
        size_m=(8.0, 8.0),
        floor=Surface("checker", (0.66, 0.52, 0.36), (0.58, 0.45, 0.30), tile_m=1.0, noise=0.04),
        walls=(ahead, wall, wall, wall),
        ceiling=Surface(rgb1=(0.93, 0.93, 0.92)),
    )


def default_scene() -> Scene:
    """The furnished room of `--scene default` (see the module doc); objects in this order:
    table, chair, box, ball."""
    ball_r = FOOTBALL_DIAMETER_M / 2
    objects = (
        SceneObject("table", (2.5, 0.6, 0.375), size=(0.8, 1.2, 0.75), rgba=(0.55, 0.36, 0.2, 1.0)),
        SceneObject("chair", (3.25, 0.6, 0.45), _yaw(180.0), size=(0.45, 0.45, 0.9), rgba=(0.2, 0.35, 0.6, 1.0)),
        SceneObject("box", (2.0, -1.1, 0.175), _yaw(20.0), size=(0.4, 0.35, 0.35), rgba=(0.78, 0.6, 0.36, 1.0)),
        SceneObject("ball", (DEFAULT_BALL_AHEAD_M, -0.1, ball_r), size=(FOOTBALL_DIAMETER_M,) * 3,
                    rgba=(0.92, 0.12, 0.1, 1.0)),
    )
    return Scene(objects=objects, room=default_room())


def random_scene(seed: int) -> Scene:
    """`--scene seed:N`: the synthetic world's room (engine.synth.world.sample_room: random
    textures and light) around its distractor objects (sample_distractors, kept off the
    robot), and a ball of the world's sizes 1.4-1.8 m ahead, within 0.35 m of the robot's
    heading, where the head camera sees it. Deterministic in `seed`."""
    from engine.synth.world import SynthConfig, name_and_colour, sample_distractors, sample_room

    rng = np.random.default_rng([int(seed), 31])
    d = float(rng.uniform(0.18, 0.26))
    ball_xy = (float(rng.uniform(1.4, 1.8)), float(rng.uniform(-0.35, 0.35)))
    _, rgba = name_and_colour(rng, "ball", "train")
    ball = SceneObject("ball", (*ball_xy, d / 2), size=(d, d, d), rgba=rgba)
    (x0, x1), (y0, y1) = START_FOOTPRINT_XY_M
    keep_clear = np.array([[x, y] for x in np.linspace(x0, x1, 4) for y in np.linspace(y0, y1, 4)] + [ball_xy])
    others = sample_distractors(rng, "train", keep_clear, SynthConfig(), world_scale=1.0)
    objects = [ball, *others]
    keep_inside = np.concatenate([keep_clear] + [np.asarray(o.pos[:2])[None] for o in objects])
    room = sample_room(rng, "train", keep_inside, world_scale=1.0)
    scene = Scene(objects=tuple(objects), room=room)
    check_clear_of_robot(scene, f"seed:{seed}")
    return scene


def resolve_scene(spec: str) -> Scene:
    """The scene of a --scene SPEC (SCENE_SPECS). A file that breaks the format, or an object
    on the robot's start footprint, raises SceneFileError naming the file and the field; a
    spec that is none of these, SceneSpecError."""
    spec = str(spec).strip()
    if spec == "default":
        return default_scene()
    if spec == "empty":
        return Scene()
    if spec.startswith("seed:"):
        try:
            seed = int(spec.removeprefix("seed:"))
        except ValueError:
            raise SceneSpecError(f"--scene {spec}: seed:N takes a whole number N, e.g. seed:3") from None
        if seed < 0:
            raise SceneSpecError(f"--scene {spec}: seed:N takes N >= 0")
        return random_scene(seed)
    if spec.endswith(".json"):
        from engine.scene_file import read_scene_file

        scene = read_scene_file(Path(spec))
        check_clear_of_robot(scene, spec)
        return scene
    raise SceneSpecError(f"--scene {spec!r}: expected {SCENE_SPECS} (a scene file ends in .json)")


def footprint_overlap_m(obj: SceneObject) -> float:
    """How far (m) an object's floor footprint (its size's x-y rectangle, turned by its yaw)
    reaches into the robot's start footprint: the least distance it would have to move to
    clear it (separating axes of the two rectangles); 0 when they do not overlap."""
    (x0, x1), (y0, y1) = START_FOOTPRINT_XY_M
    robot_centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    robot_axes, robot_half = np.eye(2), np.array([(x1 - x0) / 2, (y1 - y0) / 2])
    R = rot.quat_wxyz_to_matrix(np.asarray(obj.quat_wxyz, float))
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * np.asarray(obj.size) / 2
    points = (corners @ R.T)[:, :2] + np.asarray(obj.pos[:2])  # (8, 2) the bounding box's corners from above
    yaw = math.atan2(R[1, 0], R[0, 0])
    obj_axes = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
    robot_points = robot_centre + np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * robot_half
    depth = math.inf
    for axis in (*robot_axes, *obj_axes):
        a, b = points @ axis, robot_points @ axis
        depth = min(depth, min(a.max(), b.max()) - max(a.min(), b.min()))
        if depth <= 0:
            return 0.0
    return float(depth)


def check_clear_of_robot(scene: Scene, source: str | Path | None = None) -> None:
    """SceneFileError (naming `source`, the object's field and its name) for the first object
    standing on the robot's start footprint."""
    (x0, x1), (y0, y1) = START_FOOTPRINT_XY_M
    for i, obj in enumerate(scene.objects):
        depth = footprint_overlap_m(obj)
        if depth > 0:
            raise SceneFileError(source, f"objects[{i}]", (
                f"the {obj.kind} {object_body_name(i, obj)} at ({obj.pos[0]:g}, {obj.pos[1]:g}) overlaps the robot's "
                f"start footprint (x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m; the G1 stands at the origin facing +x) "
                f"by {100 * depth:.0f} cm; move it at least that far"))


def describe_scene(scene: Scene) -> str:
    """One line: the objects and where they are (m), for the command line."""
    if not scene.objects:
        return "an empty room"
    free = scene.free_flags(FREE_KINDS_ALLOWED)  # as robot.g1 builds it
    items = [f"{obj.kind}{' (free)' if f else ''} at ({obj.pos[0]:.2f}, {obj.pos[1]:.2f})"
             for obj, f in zip(scene.objects, free)]
    return f"a room of {scene.room.size_m[0]:.1f} x {scene.room.size_m[1]:.1f} m: " + ", ".join(items)
