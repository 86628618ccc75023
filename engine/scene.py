"""A scene is data; this module builds a MuJoCo world from it (DESIGN.md).

Both the synthetic egocentric world (`engine.synth.render`) and the robot simulation
build their worlds here, so a clip's scene looks and collides the same everywhere.

A `Scene` is a tuple of `SceneObject`s (engine.data.clip: kind, centre `pos` m,
`quat_wxyz`, full `size` m, `rgba`) and a `Room` (floor, four walls and ceiling,
each a MuJoCo builtin 2d texture, plus the light). World z up, meters, floor z = 0.

Object kinds, in the object's own frame (x its front, z up, origin at the centre of
its bounding box `size`):
- "ball":  a sphere, diameter `size[0]`.
- "box":   a box of full extent `size`.
- "table": a top board and four legs; the top's upper surface is at
           `pos.z + size.z / 2` (`table_top_height_m`).
- "shelf": two side boards (at +-y), a back board (at -x), and 2-6 horizontal
           boards, open towards +x (`shelf_board_heights_m`).
- "chair": a seat, four legs and a backrest at -x; a person sitting faces +x. The
           seat's upper surface is `CHAIR_SEAT_FRACTION` of the height above the
           chair's bottom (`seat_height_m`).
Objects are static by default (welded to the world); `build_*(..., free_kinds=
("ball", "box"))` gives balls and boxes a free joint and a plausible mass, and a scene
may say object by object which are free (`Scene.free`, which wins over free_kinds). A
free ball is a size-5 football (`FREE_BODY_MASS_KG`, rolling friction
`BALL_FRICTION`): kicked at 2 m/s it rolls about 2.4 m and stops within 5 s.

Adding bodies (the robot, the egocentric renderer's capsule person):
- MJCF text: `build_scene_xml(scene, extra_bodies_xml=..., extra_assets_xml=...)`
  pastes the text inside `<worldbody>` and `<asset>`; the world uses
  `<compiler angle="radian" autolimits="true"/>` and names everything it makes
  `floor`, `wall_*`, `ceiling`, `light_*`, `obj{i}_{kind}` (bodies) and
  `obj{i}_{kind}_{part}` (geoms), `tex_*` / `mat_*` (assets).
- MjSpec: `build_spec(scene)` returns a `mujoco.MjSpec` to edit, e.g.
  `spec.worldbody.add_body(...)`, or a robot's own MJCF (meshes, defaults and all):
  `spec.worldbody.add_frame(pos=...).attach_body(robot_spec.body("pelvis"), "g1/", "")`;
  then `spec.compile()`.
Shadows are off (`<quality shadowsize="0"/>`): CPU rendering is ~8x faster.
"""

from __future__ import annotations

import colorsys
import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterable, Sequence

import numpy as np

from engine import rotations as rot
from engine.data.clip import SceneObject

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

OBJECT_KINDS: tuple[str, ...] = ("ball", "box", "table", "shelf", "chair")
FREE_KINDS_ALLOWED: tuple[str, ...] = ("ball", "box")
FREE_BODY_MASS_KG: dict[str, float] = {"ball": 0.43, "box": 1.5}  # a size-5 football (410-450 g), a filled carton
# sliding, torsional (m) and rolling (m) friction of a free ball, condim 6 (contacts take the larger of two
# geoms' coefficients): rolling 0.008 m decelerates a rolling 0.22 m ball by ~0.5 m/s^2, so one kicked at
# 2 m/s rolls ~2.4 m and stops in ~4.8 s (carpet-like; 0.002 rolled 9 m in 8 s and on)
BALL_FRICTION: tuple[float, float, float] = (0.8, 0.02, 0.008)
TEXTURE_BUILTINS: tuple[str, ...] = ("checker", "gradient", "flat")
CHAIR_SEAT_FRACTION = 0.5  # seat upper surface above the chair's bottom, fraction of its height
WALL_NAMES: tuple[str, ...] = ("wall_px", "wall_nx", "wall_py", "wall_ny")  # at +x, -x, +y, -y
TEXTURE_PX = 256  # side of every builtin texture image, pixels


def import_mujoco():
    """Import mujoco for offscreen use: MUJOCO_GL defaults to "egl" when unset.

    MuJoCo picks its GL backend when first imported, so every module of the
    project that renders imports it through here (an explicit MUJOCO_GL wins)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    return mujoco


# ----------------------------------------------------------------------------- data


RGB = tuple[float, float, float]


@dataclass(frozen=True)
class Surface:
    """How a floor, wall or ceiling looks: a MuJoCo builtin 2d texture.

    builtin: "checker" (two colours in squares of `tile_m / 2`), "gradient" (rgb1 to
    rgb2 across one tile) or "flat" (rgb1). noise: fraction of texture pixels
    replaced by `rgb2` speckles (MuJoCo's mark="random"), gives surfaces detail.
    tile_m: meters covered by one repeat of the texture."""

    builtin: str = "flat"
    rgb1: RGB = (0.7, 0.7, 0.7)
    rgb2: RGB = (0.5, 0.5, 0.5)
    tile_m: float = 1.0
    noise: float = 0.0

    def __post_init__(self):
        if self.builtin not in TEXTURE_BUILTINS:
            raise ValueError(f"Surface.builtin must be one of {TEXTURE_BUILTINS}, got {self.builtin!r}")
        if not (self.tile_m > 0 and math.isfinite(self.tile_m)):
            raise ValueError(f"Surface.tile_m must be a positive number of meters, got {self.tile_m}")
        if not 0.0 <= self.noise <= 1.0:
            raise ValueError(f"Surface.noise must be a fraction in [0, 1], got {self.noise}")
        for name in ("rgb1", "rgb2"):
            value = getattr(self, name)
            if len(value) != 3 or not all(0.0 <= c <= 1.0 for c in value):
                raise ValueError(f"Surface.{name} must be three numbers in [0, 1], got {value!r}")


@dataclass(frozen=True)
class Room:
    """The room around the objects: a rectangle of `size_m` (x, y, full extent, m)
    centred at `center_xy` (world m), walls `wall_height_m` high, and the light.

    walls: the looks of the walls at +x, -x, +y, -y (WALL_NAMES order).
    light_dir: direction the (directional) main light shines, world frame.
    light_rgb / ambient_rgb / headlight_rgb: diffuse main light, ambient light and
    the diffuse light that moves with the rendering camera (MuJoCo's headlight)."""

    size_m: tuple[float, float] = (8.0, 8.0)
    center_xy: tuple[float, float] = (0.0, 0.0)
    wall_height_m: float = 2.8
    floor: Surface = Surface("checker", (0.55, 0.55, 0.55), (0.45, 0.45, 0.45), tile_m=1.0)
    walls: tuple[Surface, Surface, Surface, Surface] = (Surface(rgb1=(0.8, 0.8, 0.78)),) * 4
    ceiling: Surface = Surface(rgb1=(0.9, 0.9, 0.9))
    light_dir: tuple[float, float, float] = (0.3, 0.2, -1.0)
    light_rgb: RGB = (0.6, 0.6, 0.6)
    ambient_rgb: RGB = (0.3, 0.3, 0.3)
    headlight_rgb: RGB = (0.25, 0.25, 0.25)

    def __post_init__(self):
        if len(self.size_m) != 2 or not all(s > 0.5 and math.isfinite(s) for s in self.size_m):
            raise ValueError(f"Room.size_m must be two extents > 0.5 m, got {self.size_m!r}")
        if not self.wall_height_m > 0.5:
            raise ValueError(f"Room.wall_height_m must be > 0.5 m, got {self.wall_height_m}")
        if len(self.walls) != 4:
            raise ValueError(f"Room.walls must hold 4 surfaces ({', '.join(WALL_NAMES)}), got {len(self.walls)}")
        if self.light_dir[2] >= 0:
            raise ValueError(f"Room.light_dir must point down (z < 0), got {self.light_dir!r}")

    def contains_xy(self, xy: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """(..., 2) world xy -> (...,) bool: inside the walls by at least `margin_m`."""
        xy = np.asarray(xy, float)
        half = np.asarray(self.size_m) / 2 - margin_m
        return np.all(np.abs(xy - np.asarray(self.center_xy)) <= half, axis=-1)

    def clamp_xy(self, xy: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """(..., 2) world xy moved inside the walls by at least `margin_m`."""
        center, half = np.asarray(self.center_xy), np.asarray(self.size_m) / 2 - margin_m
        return np.clip(np.asarray(xy, float), center - half, center + half)

    def to_dict(self) -> dict:
        """A JSON-ready dict (tuples as lists); inverse of `Room.from_dict`."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Room":
        """Inverse of `to_dict`; raises ValueError on unknown or malformed fields."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"Room.from_dict: unknown fields {sorted(unknown)} (known: {sorted(known)})")
        values = {}
        for key, value in data.items():
            if key in ("floor", "ceiling"):
                values[key] = Surface(**{k: _tuple(v) for k, v in value.items()})
            elif key == "walls":
                values[key] = tuple(Surface(**{k: _tuple(v) for k, v in w.items()}) for w in value)
            else:
                values[key] = _tuple(value)
        return cls(**values)


@dataclass(frozen=True)
class Scene:
    """Objects in a room. `objects` may be given as any iterable of SceneObject.

    free: one bool per object, which are free bodies (only balls and boxes can be); None
    leaves it to the builders' `free_kinds`."""

    objects: tuple[SceneObject, ...] = ()
    room: Room = field(default_factory=Room)
    free: tuple[bool, ...] | None = None

    def __post_init__(self):
        objects = tuple(self.objects)
        for i, obj in enumerate(objects):
            _validate_object(obj, i)
        object.__setattr__(self, "objects", objects)
        if self.free is not None:
            free = tuple(bool(f) for f in self.free)
            if len(free) != len(objects):
                raise ValueError(f"Scene.free must hold one bool per object ({len(objects)}), got {len(free)}")
            for i, (obj, is_free) in enumerate(zip(objects, free)):
                if is_free and obj.kind not in FREE_KINDS_ALLOWED:
                    raise ValueError(f"scene object {i} ({obj.kind!r}) cannot be a free body; only "
                                     f"{FREE_KINDS_ALLOWED} can")
            object.__setattr__(self, "free", free)

    def free_flags(self, free_kinds: Iterable[str] = ()) -> tuple[bool, ...]:
        """Which objects are free bodies: `free` where the scene says, else those of `free_kinds`."""
        if self.free is not None:
            return self.free
        kinds = _check_free_kinds(free_kinds)
        return tuple(obj.kind in kinds for obj in self.objects)


def object_body_name(index: int, obj: SceneObject) -> str:
    """The MuJoCo body (and the name everywhere else: poses, recordings, the view) of object `index`."""
    return f"obj{index}_{obj.kind}"


def _tuple(value):
    return tuple(value) if isinstance(value, list) else value


def _validate_object(obj: SceneObject, index: int) -> None:
    where = f"scene object {index} ({getattr(obj, 'kind', '?')!r})"
    if not isinstance(obj, SceneObject):
        raise TypeError(f"{where}: expected an engine.data.clip.SceneObject, got {type(obj).__name__}")
    if obj.kind not in OBJECT_KINDS:
        raise ValueError(f"{where}: unknown kind; the scene builder makes {', '.join(OBJECT_KINDS)}")
    if len(obj.size) != 3 or not all(math.isfinite(s) and s > 0 for s in obj.size):
        raise ValueError(f"{where}: size must be three positive extents in meters, got {obj.size!r}")
    if len(obj.pos) != 3 or not all(math.isfinite(p) for p in obj.pos):
        raise ValueError(f"{where}: pos must be three finite meters, got {obj.pos!r}")
    qnorm = float(np.linalg.norm(obj.quat_wxyz)) if len(obj.quat_wxyz) == 4 else 0.0
    if abs(qnorm - 1.0) > 1e-2:
        raise ValueError(f"{where}: quat_wxyz must be a unit quaternion (w, x, y, z), got {obj.quat_wxyz!r}")
    if len(obj.rgba) != 4 or not all(0.0 <= c <= 1.0 for c in obj.rgba):
        raise ValueError(f"{where}: rgba must be four numbers in [0, 1], got {obj.rgba!r}")


# ----------------------------------------------------------------------------- object geometry


def _R_world_obj(obj: SceneObject) -> np.ndarray:
    return rot.quat_wxyz_to_matrix(np.asarray(obj.quat_wxyz, float))


def _local_z_to_world_z(obj: SceneObject, z_local_m: float) -> float:
    """World height of the object-frame point (0, 0, z_local_m)."""
    return float(obj.pos[2] + _R_world_obj(obj)[2, 2] * z_local_m)


def table_top_height_m(obj: SceneObject) -> float:
    """World z (m) of a table's upper surface: pos.z + size.z / 2 for an upright table."""
    if obj.kind != "table":
        raise ValueError(f"table_top_height_m needs a table, got a {obj.kind!r}")
    return _local_z_to_world_z(obj, obj.size[2] / 2)


def seat_height_m(obj: SceneObject) -> float:
    """World z (m) of a chair seat's upper surface: the chair's bottom plus
    CHAIR_SEAT_FRACTION of its height (pos.z for an upright chair)."""
    if obj.kind != "chair":
        raise ValueError(f"seat_height_m needs a chair, got a {obj.kind!r}")
    return _local_z_to_world_z(obj, -obj.size[2] / 2 + CHAIR_SEAT_FRACTION * obj.size[2])


def shelf_board_heights_m(obj: SceneObject) -> np.ndarray:
    """World z (m) of the upper surfaces of a shelf's horizontal boards, bottom first."""
    if obj.kind != "shelf":
        raise ValueError(f"shelf_board_heights_m needs a shelf, got a {obj.kind!r}")
    thick = _board_thickness(obj.size)
    return np.array([_local_z_to_world_z(obj, z + thick / 2) for z in _shelf_board_centres(obj.size)])


@dataclass(frozen=True)
class _Part:
    """One geom of an object, in the object's frame: centre (m), half sizes (m)."""

    name: str
    type: str  # "box" | "sphere"
    pos: tuple[float, float, float]
    half: tuple[float, ...]
    shade: float = 1.0  # multiplies the object's rgb


def _board_thickness(size) -> float:
    return min(0.03, 0.15 * min(size))


def _shelf_board_centres(size) -> list[float]:
    sz, thick = size[2], _board_thickness(size)
    n = int(np.clip(round(sz / 0.4) + 1, 2, 6))
    return [-sz / 2 + thick / 2 + k * (sz - thick) / (n - 1) for k in range(n)]


_CORNERS = ((1, 1), (1, -1), (-1, 1), (-1, -1))


def _ball_parts(sx, sy, sz) -> list[_Part]:
    return [_Part("ball", "sphere", (0, 0, 0), (sx / 2,))]


def _box_parts(sx, sy, sz) -> list[_Part]:
    return [_Part("box", "box", (0, 0, 0), (sx / 2, sy / 2, sz / 2))]


def _table_parts(sx, sy, sz) -> list[_Part]:
    top, leg = min(0.04, 0.2 * sz), min(0.05, 0.15 * min(sx, sy))
    leg_h = sz - top
    parts = [_Part("top", "box", (0, 0, sz / 2 - top / 2), (sx / 2, sy / 2, top / 2))]
    for i, (ax, ay) in enumerate(_CORNERS):
        centre = (ax * (sx / 2 - leg), ay * (sy / 2 - leg), -sz / 2 + leg_h / 2)
        parts.append(_Part(f"leg{i}", "box", centre, (leg / 2, leg / 2, leg_h / 2), shade=0.75))
    return parts


def _shelf_parts(sx, sy, sz) -> list[_Part]:
    t = _board_thickness((sx, sy, sz))
    parts = [
        _Part("side0", "box", (0, sy / 2 - t / 2, 0), (sx / 2, t / 2, sz / 2), shade=0.8),
        _Part("side1", "box", (0, -sy / 2 + t / 2, 0), (sx / 2, t / 2, sz / 2), shade=0.8),
        _Part("back", "box", (-sx / 2 + t / 4, 0, 0), (t / 4, sy / 2 - t, sz / 2), shade=0.65),
    ]
    for k, z in enumerate(_shelf_board_centres((sx, sy, sz))):
        parts.append(_Part(f"board{k}", "box", (t / 4, 0, z), (sx / 2 - t / 4, sy / 2 - t, t / 2)))
    return parts


def _chair_parts(sx, sy, sz) -> list[_Part]:
    seat_top = -sz / 2 + CHAIR_SEAT_FRACTION * sz  # object-frame z of the seat's upper surface
    seat_t, leg = min(0.05, 0.1 * sz), min(0.04, 0.12 * min(sx, sy))
    leg_h = seat_top - seat_t + sz / 2
    back_h = sz / 2 - seat_top  # from the seat surface to the top
    parts = [_Part("seat", "box", (0, 0, seat_top - seat_t / 2), (sx / 2, sy / 2, seat_t / 2))]
    for i, (ax, ay) in enumerate(_CORNERS):
        centre = (ax * (sx / 2 - leg / 2), ay * (sy / 2 - leg / 2), -sz / 2 + leg_h / 2)
        parts.append(_Part(f"leg{i}", "box", centre, (leg / 2, leg / 2, leg_h / 2), shade=0.7))
    for i, ay in enumerate((1, -1)):  # the back posts, above the rear legs
        centre = (-sx / 2 + leg / 2, ay * (sy / 2 - leg / 2), seat_top + back_h / 2)
        parts.append(_Part(f"post{i}", "box", centre, (leg / 2, leg / 2, back_h / 2), shade=0.7))
    board_h = 0.55 * back_h
    back_centre = (-sx / 2 + leg / 2, 0, sz / 2 - board_h / 2)
    parts.append(_Part("back", "box", back_centre, (leg / 2, sy / 2 - leg, board_h / 2)))
    return parts


_PART_BUILDERS = {"ball": _ball_parts, "box": _box_parts, "table": _table_parts, "shelf": _shelf_parts,
                  "chair": _chair_parts}


def object_parts(obj: SceneObject) -> list[_Part]:
    """The geoms that make an object, in its own frame (see the module docstring)."""
    if obj.kind not in _PART_BUILDERS:
        raise ValueError(f"unknown object kind {obj.kind!r}; the scene builder makes {', '.join(OBJECT_KINDS)}")
    return _PART_BUILDERS[obj.kind](*obj.size)


# ----------------------------------------------------------------------------- MJCF


def mjcf_floats(*values: float) -> str:
    """Numbers as MJCF attribute text: mjcf_floats(0.1, 0.2, 0.3) == "0.1 0.2 0.3"."""
    return " ".join(f"{float(v):.6g}" for v in values)


def _texture_xml(name: str, surface: Surface) -> str:
    rgb1, rgb2, repeat = mjcf_floats(*surface.rgb1), mjcf_floats(*surface.rgb2), mjcf_floats(*[1 / surface.tile_m] * 2)
    mark = f' mark="random" random="{surface.noise:.4g}" markrgb="{rgb2}"' if surface.noise > 0 else ""
    return (
        f'<texture name="tex_{name}" type="2d" builtin="{surface.builtin}" rgb1="{rgb1}" rgb2="{rgb2}" '
        f'width="{TEXTURE_PX}" height="{TEXTURE_PX}"{mark}/>\n'
        f'    <material name="mat_{name}" texture="tex_{name}" texrepeat="{repeat}" texuniform="true" '
        f'specular="0.1" shininess="0.1"/>'
    )


def _room_assets_xml(room: Room) -> str:
    items = [_texture_xml("floor", room.floor), _texture_xml("ceiling", room.ceiling)]
    items += [_texture_xml(name, surface) for name, surface in zip(WALL_NAMES, room.walls)]
    return "\n    ".join(items)


def _room_geoms_xml(room: Room) -> str:
    """Floor (z = 0), walls and ceiling as planes facing into the room, and the lights.
    Planes are half-spaces for collision (nothing passes a wall; the ceiling is
    visual only). MuJoCo draws a plane's back dark and see-through, so cameras
    belong inside the room (engine.synth.render.follow_camera_poses clamps)."""
    cx, cy = room.center_xy
    hx, hy = room.size_m[0] / 2, room.size_m[1] / 2
    hz = room.wall_height_m / 2
    big = 0.1  # plane grid spacing (rendering only)
    walls = (  # name, centre, half sizes (width, height), xyaxes (their cross product: the inward normal)
        ("wall_px", (cx + hx, cy, hz), (hy, hz), "0 -1 0 0 0 1"),
        ("wall_nx", (cx - hx, cy, hz), (hy, hz), "0 1 0 0 0 1"),
        ("wall_py", (cx, cy + hy, hz), (hx, hz), "1 0 0 0 0 1"),
        ("wall_ny", (cx, cy - hy, hz), (hx, hz), "-1 0 0 0 0 1"),
    )
    plane = mjcf_floats(hx, hy, big)
    lines = [f'<geom name="floor" type="plane" pos="{mjcf_floats(cx, cy, 0)}" size="{plane}" material="mat_floor"/>']
    for name, pos, half, xyaxes in walls:
        lines.append(f'<geom name="{name}" type="plane" pos="{mjcf_floats(*pos)}" xyaxes="{xyaxes}" '
                     f'size="{mjcf_floats(*half, big)}" material="mat_{name}"/>')
    lines.append(f'<geom name="ceiling" type="plane" pos="{mjcf_floats(cx, cy, room.wall_height_m)}" '
                 f'xyaxes="1 0 0 0 -1 0" size="{plane}" material="mat_ceiling" contype="0" conaffinity="0"/>')
    d = np.asarray(room.light_dir, float)
    d = d / np.linalg.norm(d)
    light_pos = (cx - d[0] * 3, cy - d[1] * 3, room.wall_height_m - 0.05)
    lines.append(f'<light name="light_main" directional="true" castshadow="false" pos="{mjcf_floats(*light_pos)}" '
                 f'dir="{mjcf_floats(*d)}" diffuse="{mjcf_floats(*room.light_rgb)}" specular="0.1 0.1 0.1"/>')
    fill = tuple(0.5 * c for c in room.light_rgb)  # a ceiling lamp: lights the walls the main light grazes
    lines.append(f'<light name="light_fill" directional="false" castshadow="false" '
                 f'pos="{mjcf_floats(cx, cy, room.wall_height_m - 0.1)}" dir="0 0 -1" cutoff="85" exponent="1" '
                 f'diffuse="{mjcf_floats(*fill)}" specular="0 0 0"/>')
    return "\n    ".join(lines)


def _object_xml(index: int, obj: SceneObject, free: bool) -> str:
    name = object_body_name(index, obj)
    lines = [f'<body name="{name}" pos="{mjcf_floats(*obj.pos)}" quat="{mjcf_floats(*obj.quat_wxyz)}">']
    if free:
        lines.append(f'  <freejoint name="{name}_free"/>')
    parts = object_parts(obj)
    for part in parts:
        rgba = (*(min(1.0, c * part.shade) for c in obj.rgba[:3]), obj.rgba[3])
        extra = ""
        if free:
            extra = f' mass="{FREE_BODY_MASS_KG[obj.kind] / len(parts):.6g}"'
            if obj.kind == "ball":
                extra += f' condim="6" friction="{mjcf_floats(*BALL_FRICTION)}"'  # rolls, and stops rolling
        lines.append(f'  <geom name="{name}_{part.name}" type="{part.type}" pos="{mjcf_floats(*part.pos)}" '
                     f'size="{mjcf_floats(*part.half)}" rgba="{mjcf_floats(*rgba)}"{extra}/>')
    lines.append("</body>")
    return "\n    ".join(lines)


def _check_free_kinds(free_kinds: Iterable[str]) -> frozenset[str]:
    kinds = frozenset(free_kinds)
    bad = kinds - set(FREE_KINDS_ALLOWED)
    if bad:
        raise ValueError(f"free_kinds {sorted(bad)} cannot be free bodies; only {FREE_KINDS_ALLOWED} can")
    return kinds


def build_scene_xml(
    scene: Scene,
    extra_bodies_xml: str = "",
    extra_assets_xml: str = "",
    free_kinds: Sequence[str] = (),
    offscreen_size: tuple[int, int] = (640, 480),
) -> str:
    """MJCF text of the scene's world.

    extra_bodies_xml: MJCF pasted inside <worldbody> after the room and objects.
    extra_assets_xml: MJCF pasted inside <asset>.
    free_kinds: object kinds ("ball", "box") made free bodies instead of static geoms
        (unless the scene's own `free` says object by object).
    offscreen_size: (width, height) px of MuJoCo's offscreen framebuffer, at least
        the largest image a `mujoco.Renderer` will render from this model.
    Cameras clip at 1 cm (hands close to the eyes stay visible) and beyond the room.
    """
    free = scene.free_flags(free_kinds)
    room = scene.room
    diag = float(np.hypot(*room.size_m))
    extent = max(1.0, diag / 2)
    znear_m, zfar_m = 0.01, diag + 10.0
    objects = "\n    ".join(_object_xml(i, obj, free[i]) for i, obj in enumerate(scene.objects))
    cx, cy = room.center_xy
    return f"""<mujoco model="egoprimo_scene">
  <compiler angle="radian" autolimits="true"/>
  <statistic extent="{extent:.6g}" center="{mjcf_floats(cx, cy, 1.0)}"/>
  <visual>
    <quality shadowsize="0"/>
    <global offwidth="{int(offscreen_size[0])}" offheight="{int(offscreen_size[1])}"/>
    <map znear="{znear_m / extent:.6g}" zfar="{zfar_m / extent:.6g}"/>
    <headlight ambient="{mjcf_floats(*room.ambient_rgb)}" diffuse="{mjcf_floats(*room.headlight_rgb)}"
               specular="0 0 0"/>
  </visual>
  <asset>
    {_room_assets_xml(room)}
    {extra_assets_xml}
  </asset>
  <worldbody>
    {_room_geoms_xml(room)}
    {objects}
    {extra_bodies_xml}
  </worldbody>
</mujoco>
"""


def build_spec(scene: Scene, free_kinds: Sequence[str] = (), offscreen_size: tuple[int, int] = (640, 480)):
    """The scene's world as a `mujoco.MjSpec`, for adding bodies programmatically
    (e.g. `spec.worldbody.add_body(...)`, `spec.attach(robot_spec, ...)`); compile with
    `spec.compile()`."""
    mujoco = import_mujoco()
    return mujoco.MjSpec.from_string(build_scene_xml(scene, free_kinds=free_kinds, offscreen_size=offscreen_size))


def build_model(
    scene: Scene,
    extra_bodies_xml: str = "",
    extra_assets_xml: str = "",
    free_kinds: Sequence[str] = (),
    offscreen_size: tuple[int, int] = (640, 480),
) -> "mujoco.MjModel":
    """Compile the scene's world (see build_scene_xml for the arguments)."""
    mujoco = import_mujoco()
    xml = build_scene_xml(scene, extra_bodies_xml, extra_assets_xml, free_kinds, offscreen_size)
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        raise ValueError(
            f"MuJoCo refused the scene's MJCF ({exc}); check extra_bodies_xml / extra_assets_xml"
        ) from None


# ----------------------------------------------------------------------------- random rooms


def _hsv(h: float, s: float, v: float) -> RGB:
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1))))


def _shift(rgb: RGB, dv: float) -> RGB:
    h, s, v = colorsys.rgb_to_hsv(*rgb)
    return _hsv(h, s, v + dv)


def _random_surface(rng: np.random.Generator, kind: str) -> Surface:
    """A floor ("floor"), wall ("wall") or ceiling ("ceiling") look."""
    if kind == "floor":
        builtin = rng.choice(TEXTURE_BUILTINS, p=(0.45, 0.2, 0.35))
        rgb1 = _hsv(rng.uniform(0.0, 1.0), rng.uniform(0.05, 0.6), rng.uniform(0.25, 0.8))
        tile = rng.uniform(0.3, 1.5)
    elif kind == "wall":
        builtin = rng.choice(TEXTURE_BUILTINS, p=(0.15, 0.3, 0.55))
        rgb1 = _hsv(rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.45), rng.uniform(0.5, 0.95))
        tile = rng.uniform(0.5, 3.0)
    else:
        builtin = "flat"
        rgb1 = _hsv(rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.1), rng.uniform(0.75, 0.95))
        tile = 2.0
    contrast = rng.uniform(0.08, 0.3) * rng.choice((-1.0, 1.0))
    if rng.random() < 0.7:
        rgb2 = _shift(rgb1, contrast)  # a darker or lighter shade
    else:
        rgb2 = _hsv(rng.uniform(), rng.uniform(0, 0.6), rng.uniform(0.2, 0.9))  # a second colour
    noise = float(rng.uniform(0.0, 0.06)) if kind != "ceiling" and rng.random() < 0.5 else 0.0
    return Surface(str(builtin), rgb1, rgb2, tile_m=float(tile), noise=noise)


def random_room(
    rng: np.random.Generator,
    center_xy: tuple[float, float] = (0.0, 0.0),
    min_size_m: tuple[float, float] = (6.0, 6.0),
) -> Room:
    """A room of random size (at least `min_size_m`, up to 4 m more), centred at
    `center_xy`, with random floor / wall / ceiling textures and lighting.
    Deterministic for the generator's state."""
    size = (float(min_size_m[0] + rng.uniform(0, 4)), float(min_size_m[1] + rng.uniform(0, 4)))
    wall = _random_surface(rng, "wall")
    walls = [wall] * 4
    if rng.random() < 0.35:  # an accent wall
        walls[int(rng.integers(4))] = _random_surface(rng, "wall")
    tilt, azimuth = rng.uniform(0, 0.5), rng.uniform(0, 2 * np.pi)
    light_dir = (float(np.sin(tilt) * np.cos(azimuth)), float(np.sin(tilt) * np.sin(azimuth)), float(-np.cos(tilt)))
    warmth = rng.uniform(-0.05, 0.05)
    intensity, ambient, head = rng.uniform(0.35, 0.65), rng.uniform(0.25, 0.45), rng.uniform(0.15, 0.35)
    return Room(
        size_m=size,
        center_xy=(float(center_xy[0]), float(center_xy[1])),
        wall_height_m=float(rng.uniform(2.5, 3.2)),
        floor=_random_surface(rng, "floor"),
        walls=tuple(walls),
        ceiling=_random_surface(rng, "ceiling"),
        light_dir=light_dir,
        light_rgb=(float(intensity + warmth), float(intensity), float(intensity - warmth)),
        ambient_rgb=(float(ambient),) * 3,
        headlight_rgb=(float(head),) * 3,
    )
