"""The browser view (viser): the live session, or a recorded one, drawn in a web page.

    view = BrowserView(session, port=8080)     # session: an app.live_session.LiveSession
    view.start()                               # http://127.0.0.1:8080 (loopback only by default)
    ...
    view.close()

    ReplayView(read_recording("session.mcap")).start()   # `egoprimo replay F.mcap`: a timeline

What the page shows: the simulated G1 with its meshes, each body placed where MuJoCo has
it; the SMPL body the robot tracks as a ghost skeleton `GHOST_OFFSET_M` beside it; the
scene's objects; in the side panel the egocentric camera image and, live, a prompt box and
buttons that send the same lines the REPL takes (`LiveSession.handle`), the status line
and live plots of the re-plan latency and the real-time factor; for a recording, a time
slider to scrub, Play / Pause, and the commands typed during the session.

Threads: the control loop only leaves a `LiveFrame` in `session.latest_frame`; the view's
own thread (`view`) reads the newest one `update_hz` times a second and sends what changed,
while a browser is connected. Viser sends the messages from its own event loop.

Only the view's own page may connect: a request whose Host or Origin is not the address
served (another site's page, a DNS-rebinding page) is refused with HTTP 403 and counted in
`view.refused_connections` (app.origin_guard).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from app.origin_guard import OriginGuard, viser_server_with_guard
from engine.errors import EgoPriMoError
from engine.skeleton import PARENTS

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
GHOST_OFFSET_M = np.array([0.0, 1.0, 0.0])  # the SMPL ghost stands 1 m to the robot's left (world +y)
ROBOT_COLOR = (185, 190, 200)
GHOST_COLOR = (80, 170, 255)
# behind the robot's right shoulder, looking past it at what stands ahead of it (the default scene's
# ball, box and table) with the ghost at its left
INITIAL_CAMERA_POSITION_M = (-2.2, -2.0, 2.1)
INITIAL_CAMERA_LOOK_AT_M = (1.0, 0.3, 0.5)
PLOT_WINDOW_S = 60.0  # the plots show the last minute
STATUS_EVERY_S = 0.5
_VISUAL_GROUP = 1  # the G1's visual meshes (robot.g1); group 3 holds its collision capsules
_PRIMITIVES = ("sphere", "box", "cylinder", "capsule")


class ViewError(EgoPriMoError, RuntimeError):
    """The browser view could not start (the message says why)."""


@dataclass(frozen=True)
class BodyMesh:
    """One visual geom of a MuJoCo body, in that body's frame."""

    body: int
    name: str
    vertices: np.ndarray  # (V, 3) float32, the geom's frame
    faces: np.ndarray  # (F, 3) uint32
    position_m: np.ndarray  # (3,) geom in its body's frame
    quat_wxyz: np.ndarray  # (4,)
    color: tuple[int, int, int]
    robot: bool  # one of the G1's meshes (else a scene object)
    moves: bool  # its body can move (the G1's, a free object's): drawn every update, not once


def body_meshes(model) -> list[BodyMesh]:
    """The visual geoms of a MuJoCo model as meshes: the G1's visual meshes and the scene's
    primitives (balls, boxes, ...). Collision capsules, walls and ceiling are left out; the
    floor is drawn as a grid."""
    import mujoco
    import trimesh

    meshes = []
    for g in range(model.ngeom):
        kind = mujoco.mjtGeom(int(model.geom_type[g]))
        body = int(model.geom_bodyid[g])
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
        rgba = model.geom_rgba[g]
        if kind == mujoco.mjtGeom.mjGEOM_MESH and int(model.geom_group[g]) == _VISUAL_GROUP:
            m = int(model.geom_dataid[g])
            v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
            vertices = model.mesh_vert[v0:v0 + nv].astype(np.float32)
            faces = model.mesh_face[f0:f0 + nf].astype(np.uint32)
            color, robot = ROBOT_COLOR, True
        elif body != 0 and kind.name.removeprefix("mjGEOM_").lower() in _PRIMITIVES and rgba[3] > 0.9:
            size = model.geom_size[g]
            shape = {
                mujoco.mjtGeom.mjGEOM_SPHERE: lambda: trimesh.creation.icosphere(subdivisions=2, radius=size[0]),
                mujoco.mjtGeom.mjGEOM_BOX: lambda: trimesh.creation.box(extents=2 * size),
                mujoco.mjtGeom.mjGEOM_CYLINDER: lambda: trimesh.creation.cylinder(radius=size[0], height=2 * size[1]),
                mujoco.mjtGeom.mjGEOM_CAPSULE: lambda: trimesh.creation.capsule(radius=size[0], height=2 * size[1]),
            }[kind]()
            vertices, faces = shape.vertices.astype(np.float32), shape.faces.astype(np.uint32)
            color, robot = tuple(int(255 * c) for c in rgba[:3]), False
        else:
            continue
        moves = bool(model.body_jntnum[model.body_rootid[body]] > 0)
        meshes.append(BodyMesh(body, name, vertices, faces, model.geom_pos[g].copy(), model.geom_quat[g].copy(),
                               color, robot, moves))
    return meshes


def skeleton_segments(joints_m: np.ndarray) -> np.ndarray:
    """(24, 3) SMPL joints -> (23, 2, 3) bone segments, parent to child."""
    children = [j for j in range(len(joints_m)) if PARENTS[j] >= 0]
    return np.stack([joints_m[[PARENTS[j] for j in children]], joints_m[children]], axis=1)


def _rgb255(rgb) -> tuple[int, int, int]:
    return tuple(int(round(255 * float(c))) for c in rgb[:3])


def wall_quads(room) -> list[tuple[str, np.ndarray, tuple[int, int, int]]]:
    """The room's walls as (name, (4, 3) corners m, colour): counter-clockwise seen from
    inside the room, so a front-faced mesh is seen from inside only (MuJoCo's planes)."""
    from engine.scene import WALL_NAMES

    (cx, cy), (hx, hy), h = room.center_xy, np.asarray(room.size_m) / 2, room.wall_height_m
    quads = []
    for name, surface, (start, end) in zip(WALL_NAMES, room.walls, (  # floor corners, left to right seen from inside
            ((cx + hx, cy + hy), (cx + hx, cy - hy)), ((cx - hx, cy - hy), (cx - hx, cy + hy)),
            ((cx - hx, cy + hy), (cx + hx, cy + hy)), ((cx + hx, cy - hy), (cx - hx, cy - hy)))):
        corners = np.array([[*start, 0.0], [*end, 0.0], [*end, h], [*start, h]], np.float32)
        quads.append((name, corners, _rgb255(surface.rgb1)))
    return quads


class SessionScene:
    """The 3D part of the page: the room, MuJoCo's bodies with their meshes, the SMPL ghost.

    model: the MuJoCo model (robot.g1, built from `scene`); scene: its engine.scene.Scene
    (None: the empty room)."""

    def __init__(self, server, model, scene=None):
        import mujoco

        from engine.scene import Scene

        room = (scene or Scene()).room
        page = server.scene
        page.set_up_direction("+z")
        page.add_grid("/floor", width=room.size_m[0], height=room.size_m[1], cell_size=0.5, plane="xy",
                      position=(*room.center_xy, 0.0), plane_color=_rgb255(room.floor.rgb1), plane_opacity=1.0,
                      cell_color=_rgb255(room.floor.rgb2), section_color=_rgb255(np.asarray(room.floor.rgb2) * 0.8))
        for name, corners, color in wall_quads(room):
            page.add_mesh_simple(f"/room/{name}", corners, np.array([[0, 1, 2], [0, 2, 3]], np.uint32), color=color,
                                 side="front", flat_shading=True)
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)  # where the static bodies stand
        self.bodies: dict[int, object] = {}  # MuJoCo body id -> its frame in the page
        self.meshes: dict[str, object] = {}  # MuJoCo geom name (e.g. obj0_table_top) -> its mesh in the page
        self.robot_bodies: set[int] = set()
        self.moving_bodies: list[int] = []  # redrawn by `draw`: the robot's and the free objects'
        for mesh in body_meshes(model):
            if mesh.body not in self.bodies:
                self.bodies[mesh.body] = page.add_frame(f"/bodies/b{mesh.body}", show_axes=False,
                                                        position=data.xpos[mesh.body], wxyz=data.xquat[mesh.body])
                if mesh.moves:
                    self.moving_bodies.append(mesh.body)
            if mesh.robot:
                self.robot_bodies.add(mesh.body)
            self.meshes[mesh.name] = page.add_mesh_simple(
                f"/bodies/b{mesh.body}/{mesh.name}", mesh.vertices, mesh.faces, color=mesh.color,
                position=mesh.position_m, wxyz=mesh.quat_wxyz, flat_shading=not mesh.robot)
        self.ghost = page.add_line_segments("/ghost", np.zeros((23, 2, 3), np.float32), GHOST_COLOR, thickness=0.03)
        server.initial_camera.position = INITIAL_CAMERA_POSITION_M
        server.initial_camera.look_at = INITIAL_CAMERA_LOOK_AT_M

    def draw(self, body_pos_m: np.ndarray, body_quat_wxyz: np.ndarray, reference_joints_m: np.ndarray | None) -> None:
        """(nbody, 3), (nbody, 4) MuJoCo body poses; (24, 3) SMPL joints (None: no ghost).
        Only the bodies that can move are sent."""
        for body in self.moving_bodies:
            handle = self.bodies[body]
            handle.position = body_pos_m[body]
            handle.wxyz = body_quat_wxyz[body]
        if reference_joints_m is not None:
            self.ghost.points = skeleton_segments(reference_joints_m + GHOST_OFFSET_M).astype(np.float32)

    def set_robot_visible(self, visible: bool) -> None:
        """Show or hide the G1 (the scene's objects stay)."""
        for body in self.robot_bodies:
            self.bodies[body].visible = bool(visible)


def _serve(host: str, port: int, guard: OriginGuard):
    try:
        server = viser_server_with_guard(guard, host, port, verbose=False)
    except OSError as error:
        raise ViewError(f"could not serve the browser view on http://{host}:{port}: {error} (another egoprimo? "
                        "pass --port)") from None
    server.gui.configure_theme(titlebar_content=None, control_width="large")
    return server


class _ServedPage:
    """What both views share: a viser server on host:port and the thread that redraws it."""

    def __init__(self, host: str, port: int, update_hz: float):
        self.host, self.port = host, int(port)
        self.update_hz = float(update_hz)
        self.server = None
        self.scene: SessionScene | None = None
        self.guard = OriginGuard(host)  # only the view's own page gets in (app.origin_guard)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def refused_connections(self) -> int:
        """Requests refused because their Host or Origin is not this view's (another site's page)."""
        return self.guard.refused

    def _serve(self, model, scene=None) -> None:
        self.server = _serve(self.host, self.port, self.guard)
        self.port = self.server.get_port()  # viser moves on to the next free port: say where it is
        self.guard.port = self.port  # and the page's Host / Origin name that port
        self.scene = SessionScene(self.server, model, scene)

    def _run(self, name: str, target) -> None:
        self._thread = threading.Thread(target=target, name=name, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self.server is not None:
            self.server.stop()
            self.server = None


class BrowserView(_ServedPage):
    """A LiveSession in the browser (see the module doc)."""

    def __init__(self, session, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, update_hz: float = 30.0):
        super().__init__(host, port, update_hz)
        self.session = session
        self.updates = 0  # scene updates sent to connected browsers
        self._update_times: deque[float] = deque(maxlen=120)
        self._plot: deque[tuple[float, float, float, float]] = deque(maxlen=int(PLOT_WINDOW_S / STATUS_EVERY_S) + 1)
        self._last_frame = None
        self._last_ego_s = None
        self._next_status = 0.0


    # -- life cycle
    def start(self) -> None:
        self._serve(self.session.sim.model, self.session.sim.scene)
        self._build_panel()
        self._run("view", self._loop)


    def set_robot_visible(self, visible: bool) -> None:
        self.scene.set_robot_visible(visible)

    def update_rate_hz(self) -> float:
        """Scene updates per wall second over the last ~4 s (0 when no browser is connected)."""
        times = [t for t in self._update_times if t > time.perf_counter() - 4.0]
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 and times[-1] > times[0] else 0.0

    # -- the panel
    def _build_panel(self) -> None:
        import viser.uplot as uplot

        gui = self.server.gui
        with gui.add_folder("Prompt"):
            self.prompt_box = gui.add_text("Prompt", "", hint="what the body should do, e.g. wave your right hand")
            self.send_button = gui.add_button("Send")
            self.mode_buttons = gui.add_button_group("Mode", ("generate", "mimic"))
            self.stop_button = gui.add_button("Stop (hold the pose)")
            self.reset_button = gui.add_button("Reset")
            self.answer = gui.add_markdown("")
        with gui.add_folder("Egocentric camera"):
            self.ego_image = gui.add_image(np.zeros((128, 128, 3), np.uint8), label="head camera", format="jpeg")
        with gui.add_folder("Status"):
            self.status_text = gui.add_markdown("starting")
            empty = (np.zeros(1), np.zeros(1), np.zeros(1))
            self.latency_plot = gui.add_uplot(
                empty, (uplot.Series(label="t (s)"), uplot.Series(label="re-plan (ms)", stroke="blue", width=2),
                        uplot.Series(label="prompt-to-motion (ms)", stroke="orange", width=2)),
                title="latency", aspect=2.0)
            self.rtf_plot = gui.add_uplot(
                (np.zeros(1), np.zeros(1)),
                (uplot.Series(label="t (s)"), uplot.Series(label="real-time factor", stroke="green", width=2)),
                title="real-time factor", aspect=2.0)

        self.send_button.on_click(lambda event: self._send(self.prompt_box.value))
        self.mode_buttons.on_click(lambda event: self._send(f"/mode {event.target.value}"))
        self.stop_button.on_click(lambda event: self._send("/stop"))
        self.reset_button.on_click(lambda event: self._send("/reset"))

    def _send(self, line: str) -> None:
        """A line from the page, handled as the REPL handles it; the answer shows under the buttons."""
        if not line.strip():
            self.answer.content = "type a prompt first, e.g. *wave your right hand*"
            return
        answer = self.session.handle(line, origin="browser")  # no file paths, no /quit (app.live_session)
        self.session.say(f"browser > {line.strip()[:120]}: {answer.text.splitlines()[0] if answer.text else ''}")
        self.answer.content = ("" if answer.ok else "**error:** ") + answer.text.replace("\n", "  \n")

    # -- updates
    def _loop(self) -> None:
        period = 1.0 / self.update_hz
        next_t = time.perf_counter()
        while not self._stop.is_set():
            next_t += period
            try:
                if self.server.get_clients():
                    self._update()
            except Exception as error:  # a view that cannot draw must not stop the session
                log.warning("browser view: update failed: %s", error)
            self._stop.wait(max(0.0, next_t - time.perf_counter()))
            next_t = max(next_t, time.perf_counter() - period)

    def _update(self) -> None:
        frame = self.session.latest_frame
        now = time.perf_counter()
        if frame is not None and frame is not self._last_frame:
            self._last_frame = frame
            with self.server.atomic():
                self.scene.draw(frame.body_pos_m, frame.body_quat_wxyz, frame.reference_joints_m)
            self.updates += 1
            self._update_times.append(now)
        ego = self.session.latest_ego
        if ego is not None and ego[0] != self._last_ego_s:
            self._last_ego_s = ego[0]
            self.ego_image.image = ego[1]
        if now >= self._next_status:
            self._next_status = now + STATUS_EVERY_S
            self._update_status()

    def _update_status(self) -> None:
        s = self.session.engine.status()
        self.status_text.content = self.session.status_line().replace(" | ", "  \n") + (
            f"  \nview {self.update_rate_hz():.0f} updates/s")
        self._plot.append((self.session.clock_s, 1e3 * s.last_replan_s, 1e3 * s.prompt_to_motion_s,
                           self.session.real_time_factor()))
        rows = np.array([r for r in self._plot if r[0] >= self.session.clock_s - PLOT_WINDOW_S], np.float64)
        self.latency_plot.data = (rows[:, 0], rows[:, 1], rows[:, 2])
        self.rtf_plot.data = (rows[:, 0], rows[:, 3])


class ReplayView(_ServedPage):
    """A recorded session (app.recording) in the browser: the recorded robot state, scene
    objects and SMPL motion on a timeline to scrub and play, with the ego frames and the
    commands of the time. A recording without a scene (made before there was one) shows the
    empty room it was made in."""

    def __init__(self, recording, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, update_hz: float = 30.0):
        import mujoco

        from robot import g1

        super().__init__(host, port, update_hz)
        self.recording = recording
        self.world = recording.scene()  # engine.scene.Scene, or None
        self.model = g1.build_g1_model(self.world)
        self.data = mujoco.MjData(self.model)
        self.object_times, names, self.object_poses = recording.object_poses()  # (T,), (T, n, 7)
        # (index in the recorded poses, qpos address) of each free object: put where /scene has it
        if self.world is not None and len(self.object_times):
            known, _, qpos = g1.scene_object_indices(self.model, self.world)
            adr = dict(zip(known, qpos))
            self._object_qpos = [(k, int(adr.get(name, -1))) for k, name in enumerate(names) if adr.get(name, -1) >= 0]
        else:
            self._object_qpos = []
        self._qpos_idx = g1.joint_qpos_indices(self.model)
        base = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, g1.BASE_JOINT)
        self._base_qpos = int(self.model.jnt_qposadr[base])
        self.state_times, self.base_pos, self.base_quat, self.joint_pos = recording.robot_joint_positions()
        self.motion_times, self.motion_joints = recording.followed_joints()
        self.ego = recording.topic("/ego/image")
        self.ego_times = np.array([t for t, _ in self.ego])
        self.commands = recording.topic("/command")
        self.start_s, self.end_s = float(self.state_times[0]), float(self.state_times[-1])
        self.time_s = self.start_s
        self.playing = False
        self._shown_ego = -1


    def start(self) -> None:
        self._serve(self.model, self.world)
        gui = self.server.gui
        with gui.add_folder("Replay"):
            self.slider = gui.add_slider("Time (s)", min=round(self.start_s, 2), max=round(self.end_s, 2), step=0.05,
                                         initial_value=round(self.start_s, 2))
            self.play_button = gui.add_button("Play")
            self.pause_button = gui.add_button("Pause")
            self.speed = gui.add_slider("Speed", min=0.25, max=4.0, step=0.25, initial_value=1.0)
            self.command_text = gui.add_markdown("")
        with gui.add_folder("Egocentric camera"):
            self.ego_image = gui.add_image(np.zeros((128, 128, 3), np.uint8), label="head camera", format="jpeg")
        self.slider.on_update(lambda event: self._on_slider())
        self.play_button.on_click(lambda event: self.play())
        self.pause_button.on_click(lambda event: self.pause())
        self.seek(self.start_s)
        self._run("replay-view", self._loop)


    def play(self) -> None:
        if self.time_s >= self.end_s:
            self.time_s = self.start_s
        self.playing = True

    def pause(self) -> None:
        self.playing = False

    def seek(self, t_s: float) -> None:
        """Show the recording at t_s (clamped to it)."""
        self.time_s = float(np.clip(t_s, self.start_s, self.end_s))
        self._draw()

    def body_poses(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's (nbody, 3) positions and (nbody, 4) quaternions of the recorded robot and
        scene objects at t_s."""
        import mujoco

        k = int(np.clip(np.searchsorted(self.state_times, t_s, side="right") - 1, 0, len(self.state_times) - 1))
        self.data.qpos[self._base_qpos:self._base_qpos + 3] = self.base_pos[k]
        self.data.qpos[self._base_qpos + 3:self._base_qpos + 7] = self.base_quat[k]
        self.data.qpos[self._qpos_idx] = self.joint_pos[k]
        if self._object_qpos:
            m = int(np.clip(np.searchsorted(self.object_times, t_s, side="right") - 1, 0, len(self.object_times) - 1))
            for index, adr in self._object_qpos:
                self.data.qpos[adr:adr + 7] = self.object_poses[m, index]
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.xpos.copy(), self.data.xquat.copy()

    def _on_slider(self) -> None:
        if abs(self.slider.value - self.time_s) > 0.051:  # the user moved it (not the player)
            self.playing = False
            self.seek(self.slider.value)

    def _draw(self) -> None:
        t = self.time_s
        pos, quat = self.body_poses(t)
        m = int(np.clip(np.searchsorted(self.motion_times, t, side="right") - 1, 0, len(self.motion_times) - 1))
        with self.server.atomic():
            self.scene.draw(pos, quat, self.motion_joints[m])
            self.slider.value = round(t, 2)
        if len(self.ego_times):
            e = int(np.clip(np.searchsorted(self.ego_times, t, side="right") - 1, 0, len(self.ego_times) - 1))
            if e != self._shown_ego:
                self._shown_ego = e
                self.ego_image.image = _decode_jpeg(self.ego[e][1]["data"])
        said = [f"**{when:.1f} s** > {c['line']}" for when, c in self.commands if when <= t][-6:]
        self.command_text.content = "  \n".join(said) or "no command yet"

    def _loop(self) -> None:
        period = 1.0 / self.update_hz
        last = time.perf_counter()
        while not self._stop.wait(period):
            now = time.perf_counter()
            if self.playing:
                try:
                    self.time_s = min(self.time_s + (now - last) * float(self.speed.value), self.end_s)
                    self._draw()
                except Exception as error:
                    log.warning("replay view: update failed: %s", error)
                if self.time_s >= self.end_s:
                    self.playing = False
            last = now


def _decode_jpeg(data_b64: str) -> np.ndarray:
    import base64

    import cv2

    image = cv2.imdecode(np.frombuffer(base64.b64decode(data_b64), np.uint8), cv2.IMREAD_COLOR)
    return np.ascontiguousarray(image[..., ::-1])  # RGB
