"""One live session: the simulated G1, its head camera, the streaming engine and the
commands that steer them. The REPL, scripted runs (and the Zenoh bridge and the browser
view) all drive a session through `LiveSession.handle(line, origin)`.

Where a line comes from decides what it may do: the terminal (the REPL, a script, stdin)
may do everything; a line from the network (`zenoh`, `browser`) names no file path
(`/record start` takes at most a bare file name, written inside `recordings_dir` under a
new name when that one is taken), cannot /quit, and asks for at most NETWORK_MAX_STEPS
sampler steps. Everything the session prints is stripped of control characters first, so
no payload can write escape sequences to the user's terminal.

Threads: the control loop (`control`: physics, the QP, the head camera at `camera_fps`,
the clock) runs on its own thread, paced to the wall clock; the engine's `planner` and
`ego-encoder` threads send their work to the model (in its own process, given as a
ModelProcess) and wait; a source other than the sim camera is read on `ego-source`
(app.sources); the caller's thread (the REPL) only sends commands and reads `status()`,
so typing never blocks the simulation.
"""

from __future__ import annotations

import logging
import math
import os
import re
import threading
import time
import unicodedata
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from app.sources import SourceFeeder, open_source, parse_source
from engine.errors import EgoPriMoError
from engine import rotations as rot
from engine.model_process import PlanningModel
from engine.motion import FloorPose, body_root, floor_compose, floor_relative
from engine.scene import Scene
from engine.streaming import MODES, StreamConfig, StreamError, StreamingEngine
from robot.live import LiveConfig, LiveTracker
from robot.retarget import yaw_of
from robot.sim import SimulatedG1
from robot.stand_in import STAND_INS
from robot.world import default_scene

log = logging.getLogger(__name__)

HELP = {
    "/help": "this list",
    "/mode generate|mimic": "prompt-driven generation, or mimicking an egocentric stream",
    "/source": "where the egocentric input comes from (set with `egoprimo run --source ...`)",
    "/record start [F.mcap]|stop": "record the session to MCAP (default: recordings/egoprimo-DATE-TIME.mcap)",
    "/stop": "hold the pose now (until the next prompt)",
    "/reset": "reset the simulation (the robot standing, the scene's objects where they started) and the engine",
    "/status": "mode, prompt, real-time factor, re-plan latency, falls",
    "/steps N": "sampler steps per re-plan (1-100, 1-16 over the network; default 5)",
    "/quit": "end the session",
}


ORIGINS = ("terminal", "zenoh", "browser")  # where a line came from: the terminal, or the network
_SAID_AS = {"terminal": "the terminal", "zenoh": "Zenoh", "browser": "the browser view"}
PUSHED_FRAME_SPACING_S = 1e-3  # two pushed frames in one control tick are stamped this far apart
NETWORK_MAX_STEPS = 16  # a re-plan at 16 steps takes ~0.6 s on a laptop CPU; at 100, 3.5-4 s
_BARE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def terminal_safe(text: str) -> str:
    """text with its control characters (ESC, BEL, CR, ...) shown as \\xNN escapes; newlines kept."""
    return "".join(c if c == "\n" or unicodedata.category(c)[0] != "C" else c.encode("unicode_escape").decode()
                   for c in str(text))


def free_recording_path(folder: Path, name: str) -> Path:
    """folder/name, or folder/stem-2.mcap, -3, ... when that is taken: a recording never overwrites another."""
    path = Path(folder) / name
    k = 2
    while path.exists():
        path = Path(folder) / f"{Path(name).stem}-{k}{Path(name).suffix}"
        k += 1
    return path


MIMIC_NEEDS_A_WEARER = ("mimic follows a wearer's egocentric stream: start with `egoprimo run --mode mimic "
                        "--source replay:F.npz|replay:F.mcap|video:F|webcam`")


def limit_malloc_arenas(arenas: int = 2) -> bool:
    """Cap glibc's malloc arenas. Each thread that allocates (control, planner, encoder,
    source) otherwise gets its own arena, and their fragmentation grew the main process
    18 MB in 110 s of a live session; with 2 arenas, 4 MB. Also set for the processes this
    one starts afterwards. False where the C library is not glibc."""
    os.environ.setdefault("MALLOC_ARENA_MAX", str(arenas))
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        return libc.mallopt(-8, int(arenas)) == 1  # M_ARENA_MAX
    except (OSError, AttributeError):
        return False


class CommandError(EgoPriMoError, ValueError):
    """A line the session does not understand; the answer says what it takes."""


@dataclass(frozen=True)
class SessionConfig:
    camera_fps: float = 10.0  # head camera frames into the egocentric buffer
    camera_size_px: int = 128  # square; the synthetic world's ego frames are 128 x 128
    realtime: bool = True  # pace the simulation to the wall clock
    stream: StreamConfig = field(default_factory=StreamConfig)
    # the clock waits for every re-plan it starts (and does not keep to the wall clock): a seeded
    # session then moves exactly the same way whatever the timing of its threads (tests, benches)
    lockstep: bool = False
    recordings_dir: Path = Path("recordings")  # `/record start [NAME]` without a path writes here
    # the world the robot stands in (robot.world: `egoprimo run --scene`); its objects are simulated,
    # rendered by the head camera, drawn in the view, recorded on /scene and put back by /reset
    scene: Scene = field(default_factory=default_scene)
    # the past the engine forecasts from is the motion the robot executed: the plan's posture at the robot's own
    # pelvis place and heading, so the plans go on from where it is (and the walks go where the plan will stand).
    # Off by default: on, the model's plans, each starting from a robot that lags, walked 1.7 x and turned 3.5 x
    # faster ("walk forward" 4.6 m in 6 s, "turn left" 870 degrees), and the robot followed them worse (0.29 m
    # walked, 0.34 m 10 s later; the turn aliased past 180 degrees in the 2 s look-ahead and the robot turned 44
    # degrees, late) than the plans it was given (0.40 m, 1.31 m; +19, +86 degrees): bench/live_walk.py
    forecast_from_robot: bool = False
    live: LiveConfig = LiveConfig()  # how the robot follows the plans (robot.live: limits, stepping, stand-ins)


@dataclass(frozen=True)
class LiveFrame:
    """What the session looks like at one moment, taken by the control loop every
    1 / FRAME_FPS simulated seconds (the view and the Zenoh bridge read `latest_frame`).
    World frame, m; MuJoCo's bodies in the model's order."""

    time_s: float
    base_pos_m: np.ndarray  # (3,) the pelvis
    base_quat_wxyz: np.ndarray  # (4,)
    body_pos_m: np.ndarray  # (nbody, 3) every MuJoCo body (the robot's and the scene's)
    body_quat_wxyz: np.ndarray  # (nbody, 4)
    joint_pos_rad: np.ndarray  # (29,) the G1's joints, robot.g1.JOINT_NAMES order
    reference_joints_m: np.ndarray  # (24, 3) the SMPL body the robot tracks, at time_s
    fallen: bool  # the tracker saw a fall on this tick (the robot restarts standing)
    falls: int


FRAME_FPS = 30.0


@dataclass
class Answer:
    """What a command did: one line for the user; `quit` ends the session."""

    text: str
    ok: bool = True
    quit: bool = False


class LiveSession:
    """sim + tracker + engine, steered by `handle(line)`. `start()` makes the first plan
    (one model call) and starts the control loop; `close()` stops everything."""

    def __init__(self, model: PlanningModel, config: SessionConfig = SessionConfig(),
                 mode: str = "generate", source: str = "sim", say: Callable[[str], None] | None = None):
        if mode not in MODES:
            raise CommandError(f"unknown mode {mode!r}; the modes are {', '.join(MODES)}")
        self.config = config
        try:  # opened first: a bad source fails before anything starts (and the model is let go)
            self.source_spec = parse_source(source)
            if mode == "mimic" and self.source_spec.kind == "sim":
                raise CommandError(MIMIC_NEEDS_A_WEARER)
            stream = None if self.source_spec.kind in ("sim", "zenoh") else open_source(self.source_spec,
                                                                                        config.camera_size_px)
        except EgoPriMoError:
            model.close()
            raise
        self.source = str(self.source_spec)
        said = say or (lambda text: log.info(text))
        self.say = lambda text: said(terminal_safe(text))
        self.error_listeners: list[Callable[[str], None]] = []  # the Zenoh bridge: session errors go out
        self.dropped_inputs: dict[str, int] = {}  # network inputs dropped unread, per key (the bridge counts)
        # CPU rendering (Mesa llvmpipe) spreads each head-camera frame over every core, under
        # the model's; one render thread keeps it on the control loop's core (an explicit setting wins)
        os.environ.setdefault("LP_NUM_THREADS", "1")
        limit_malloc_arenas()
        self.sim = SimulatedG1(config.scene, realtime=config.realtime and not config.lockstep)
        self.tracker = LiveTracker(self.sim, config=config.live)
        self.engine = StreamingEngine(model, config.stream, mode=mode)  # owns the model from here
        self.engine.error_listeners.append(lambda message: self.say(f"engine: {message}"))
        self.feeder = None if stream is None else SourceFeeder(stream, self.engine.ego, lambda: self.clock_s,
                                                                 self._source_frame, self.say)
        self.pushed_frames = 0  # frames that came in through push_ego_frame (--source zenoh)
        self._last_pushed_frame_s = -math.inf
        self.pushed_poses = 0
        self.recorder = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._failed: BaseException | None = None
        self._reset_requested = threading.Event()
        self._release_requested = threading.Event()
        self._ticks: deque[tuple[float, float]] = deque(maxlen=2000)  # (wall s, clock s)
        self._next_camera_s = 0.0
        self._next_record_s = 0.0
        self._next_frame_s = 0.0
        self.latest_frame: LiveFrame | None = None  # replaced (never changed) FRAME_FPS times a simulated second
        self.latest_ego: tuple[float, np.ndarray] | None = None  # (time s, (H, W, 3) uint8) the last ego frame
        self.ticks = 0
        self.walk_warned = False
        self._holds_reported = 0  # the tracker's holds the user has heard of
        self._root_tie: tuple[FloorPose, FloorPose] | None = None  # (the plan's body, the robot) at the last tie

    # -- life cycle
    def start(self, threaded: bool = True) -> None:
        """The first plan, then the control loop on its thread; threaded=False leaves the
        stepping to the caller (`step_until`: tests and benches that drive the clock)."""
        self.engine.start(0.0)
        self.tracker.reset(self.engine.joints_at)
        self._tie_root(self.clock_s)
        if self.feeder is not None:
            self.feeder.start()
        if threaded:
            self._thread = threading.Thread(target=self._control_loop, name="control", daemon=True)
            self._thread.start()

    def step_until(self, clock_s: float) -> None:
        """Run the control loop in the caller's thread until the session clock reaches clock_s
        (a session started with threaded=False)."""
        if self._thread is not None:
            raise CommandError("this session's control loop runs on its own thread; step_until is for a session "
                               "started with threaded=False")
        while self.clock_s < clock_s:
            self._tick()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        if self.feeder is not None:
            self.feeder.close()
        self.engine.close()
        self.tracker.close()
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        if self._thread is None:
            self.sim.close()  # else the control thread closed it: its GL context lives there

    def request_stop(self) -> None:
        """End the control loop (the caller then `close()`s)."""
        self._stop.set()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def clock_s(self) -> float:
        return self.tracker.clock_s

    def wait_until(self, clock_s: float, timeout_s: float | None = None) -> bool:
        """Block until the session clock reaches clock_s (False if the loop stopped first)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while self.running and self.clock_s < clock_s:
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        if self._failed is not None:
            raise self._failed
        return self.clock_s >= clock_s

    # -- commands
    def handle(self, line: str, origin: str = "terminal") -> Answer:
        """A prompt or a slash command, as typed, from `origin` (one of ORIGINS: what it may do
        is in the module doc); never raises for bad input."""
        if origin not in ORIGINS:
            raise CommandError(f"unknown origin {origin!r}; the origins are {', '.join(ORIGINS)}")
        if not isinstance(line, str):
            return Answer(f"expected text, got {type(line).__name__}", ok=False)
        text = line.strip()
        try:
            answer = self._command(text, origin) if text.startswith("/") else self._prompt(text)
        except (CommandError, StreamError) as error:
            answer = Answer(str(error), ok=False)
        if self.recorder is not None:
            self.recorder.command(self.clock_s, text, answer.text, answer.ok)
        return answer

    def _prompt(self, text: str) -> Answer:
        cleaned = self.engine.prompt(text)
        self._release_requested.set()  # a robot held after a bad reference moves again (on the control thread)
        return Answer(f"prompt: {cleaned!r} (re-planning now)")

    def _command(self, text: str, origin: str = "terminal") -> Answer:
        verb, _, arg = text.partition(" ")
        arg = arg.strip()
        network, who = origin != "terminal", _SAID_AS[origin]
        if verb == "/help":
            width = max(len(k) for k in HELP)
            return Answer("\n".join(f"{k.ljust(width)}  {v}" for k, v in HELP.items())
                          + "\nanything else is a prompt, e.g. 'wave your right hand'")
        if verb == "/quit":
            if network:
                raise CommandError(f"/quit is the terminal's: {who} cannot end the session")
            return Answer("bye", quit=True)
        if verb == "/stop":
            self.engine.hold()
            return Answer("holding the pose (a prompt moves on)")
        if verb == "/reset":
            self._reset_requested.set()
            return Answer("resetting the simulation and the engine")
        if verb == "/status":
            return Answer(self.status_line())
        if verb == "/steps":
            most = NETWORK_MAX_STEPS if network else 100
            try:
                steps = int(arg)
            except ValueError:
                raise CommandError(f"/steps takes an integer from 1 to {most}, got {arg[:40]!r}") from None
            if network and steps > most:
                raise CommandError(f"/steps from {who} takes at most {most} (each step costs every re-plan ~40 ms "
                                   f"here), got {steps}; the terminal may ask for up to 100")
            return Answer(f"sampler steps: {self.engine.set_steps(steps)}")
        if verb == "/mode":
            if not arg:
                return Answer(f"mode: {self.engine.mode} (choose from {', '.join(MODES)})")
            if arg == "mimic" and self.source_spec.kind == "sim":
                raise CommandError(MIMIC_NEEDS_A_WEARER)
            self.engine.set_mode(arg)
            return Answer(f"mode: {arg}")
        if verb == "/source":
            if arg and arg != self.source:
                raise CommandError(f"this session's source is {self.source!r}; start `egoprimo run --source {arg}` "
                                   "to use another")
            if self.source_spec.kind == "zenoh":
                return Answer(f"source: zenoh ({self.pushed_frames} frames and {self.pushed_poses} head poses in "
                              "on egoprimo/<robot>/ego/frame and .../ego/pose)")
            if self.feeder is None:
                return Answer(f"source: {self.source} (the robot's head camera, {self.config.camera_fps:g} fps)")
            head = "with head poses" if self.feeder.stream.has_head_pose else "no head poses (masked)"
            return Answer(f"source: {self.source} ({head}; {self.feeder.frames_pushed} frames in, "
                          f"pass {self.feeder.passes + 1})")
        if verb == "/record":
            return self._record(arg, origin)
        raise CommandError(f"unknown command {verb[:40]!r}; /help lists the commands")

    def _record(self, arg: str, origin: str = "terminal") -> Answer:
        action, _, path = arg.partition(" ")
        if action == "start":
            if self.recorder is not None:
                raise CommandError(f"already recording to {self.recorder.path.name}; /record stop first")
            self.start_recording(self._recording_target(path.strip(), origin))
            shown = self.recorder.path if origin == "terminal" else self.recorder.path.name
            return Answer(f"recording to {shown}")
        if action == "stop":
            if self.recorder is None:
                raise CommandError("not recording; /record start [F.mcap] starts")
            path = self.recorder.path if origin == "terminal" else self.recorder.path.name
            self.stop_recording()
            return Answer(f"recording closed: {path}")
        raise CommandError(f"/record takes start [F.mcap] or stop, got {arg[:40]!r}")

    def _recording_target(self, path: str, origin: str) -> Path:
        """Where `/record start [path]` writes. The terminal names any path (or none: a dated name in
        recordings_dir); the network names at most a bare file name, in recordings_dir, never a taken one."""
        if origin == "terminal" and path:
            return Path(path)
        name = path or time.strftime("egoprimo-%Y%m%d-%H%M%S.mcap")
        if not name.endswith(".mcap"):
            name += ".mcap"
        if not _BARE_NAME.fullmatch(name) or ".." in name:
            raise CommandError(f"/record start from {_SAID_AS[origin]} takes a bare file name (letters, digits, . _ -; it is "
                               f"written in the recordings folder), got {path[:60]!r}")
        return free_recording_path(self.config.recordings_dir, name)

    def start_recording(self, path: Path) -> None:
        from app.recording import SessionRecorder

        recorder = SessionRecorder(path, mode=self.engine.mode, source=self.source, scene=self.sim.scene)
        recorder.plan(self.engine.plan)
        self.engine.plan_listeners.append(recorder.plan)
        self.recorder = recorder

    def stop_recording(self) -> None:
        recorder, self.recorder = self.recorder, None
        if recorder is not None:
            if recorder.plan in self.engine.plan_listeners:
                self.engine.plan_listeners.remove(recorder.plan)
            recorder.close()

    # -- status
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second over the last ~2 s."""
        ticks = list(self._ticks)
        if len(ticks) < 2:
            return math.nan
        wall0, clock0 = next(((w, c) for w, c in ticks if w >= ticks[-1][0] - 2.0), ticks[0])
        wall = ticks[-1][0] - wall0
        return (ticks[-1][1] - clock0) / wall if wall > 0 else math.nan

    def status_line(self) -> str:
        s = self.engine.status()
        parts = [f"mode {s.mode}", f"prompt {s.prompt!r}" + (" (holding)" if s.holding else ""),
                 f"t {self.clock_s:.1f} s", f"RTF {self.real_time_factor():.2f}",
                 f"re-plan {1e3 * s.last_replan_s:.0f} ms (median {1e3 * s.median_replan_s:.0f})",
                 f"plans {s.replans}", f"falls {self.tracker.falls}"]
        tracker = self.tracker
        if tracker.kicking:
            parts.append(f"kicking (kick {tracker.kicks + 1})")
        elif tracker.stepping:
            parts.append(f"stepping (walk {tracker.walks + 1})")
        if tracker.reference_lag_m >= 0.05:
            parts.append(f"{tracker.reference_lag_m:.2f} m behind the reference")
        if tracker.stand_in:
            parts.append(f"stand-in: the robot {STAND_INS[tracker.stand_in]}")
        if tracker.blocked_by:
            parts.append(f"the way is blocked by {tracker.blocked_by}")
        if s.errors:
            parts.append(f"errors {s.errors}")
        if self.recorder is not None:
            parts.append(f"recording {self.recorder.path.name}")
        if self.tracker.held_reason:
            parts.append(f"robot held: {self.tracker.held_reason[:80]} (a prompt moves on)")
        dropped = sum(self.dropped_inputs.values())
        if dropped:
            parts.append(f"inputs dropped {dropped}")
        return " | ".join(parts)

    def report_error(self, message: str) -> None:
        """A session error the user must see: printed, and sent to the error listeners (Zenoh)."""
        self.say(message)
        for listener in list(self.error_listeners):
            try:
                listener(message)
            except Exception as error:
                log.warning("an error listener failed: %s", error)

    # -- an egocentric stream pushed from outside (--source zenoh)
    def push_ego_frame(self, image: np.ndarray) -> float:
        """An egocentric frame ((H, W, 3) uint8 RGB) arriving now: square-cropped to the camera
        size and put in the buffer at the session clock; its time (s). StreamError if it is
        not an image, CommandError if this session reads another source."""
        from app.sources import square

        self.check_pushed_source("frames")
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or min(image.shape[:2]) < 8:
            raise StreamError(f"an egocentric frame is (H, W, 3) uint8 RGB, at least 8 x 8, got {image.shape} "
                              f"{image.dtype}")
        # frames that arrive within one control tick (or while the loop is held up) are stamped just after the
        # one before: the buffer takes frames in time order only, and stamping them is this session's job
        t = max(self.clock_s, self._last_pushed_frame_s + PUSHED_FRAME_SPACING_S)
        image = square(image, self.config.camera_size_px)
        self.engine.ego.push_frame(t, image)
        self._last_pushed_frame_s = t
        self.pushed_frames += 1
        self._source_frame(t, image, None)
        return t

    def push_ego_pose(self, pose7: np.ndarray) -> float:
        """The egocentric camera's pose now (position m + quat wxyz, world, z up); its time (s)."""
        self.check_pushed_source("head poses")
        t = self.clock_s
        self.engine.ego.push_head(t, pose7)
        self.pushed_poses += 1
        return t

    def check_pushed_source(self, what: str) -> None:
        if self.source_spec.kind != "zenoh":
            raise CommandError(f"this session's egocentric source is {self.source}; it takes {what} from outside "
                               "only when started with `egoprimo run --source zenoh`")

    def _report_hold(self) -> None:
        """After the tracker started holding the pose on a refused reference (robot.live), or a
        reset did: the engine holds too (no re-plan until a prompt), and the user hears why, once."""
        if self.tracker.holds > self._holds_reported:
            self._holds_reported = self.tracker.holds
            self.engine.hold()
            self.report_error(f"the robot holds its pose: {self.tracker.held_reason} (a prompt moves on)")

    def _frame(self, t: float, fallen: bool) -> LiveFrame:
        data, state = self.sim.data, self.sim.observe()  # observe() returns copies already
        return LiveFrame(time_s=t, base_pos_m=state.base_pos_m, base_quat_wxyz=state.base_quat_wxyz,
                         body_pos_m=data.xpos.copy(), body_quat_wxyz=data.xquat.copy(),
                         joint_pos_rad=state.joint_pos_rad,
                         reference_joints_m=np.asarray(self.engine.joints_at(t), np.float64).copy(),
                         fallen=fallen, falls=self.tracker.falls)

    def _source_frame(self, t_s, image, pose7) -> None:
        self.latest_ego = (t_s, image)
        recorder = self.recorder
        if recorder is not None:
            recorder.ego_frame(t_s, image, pose7)

    # -- the robot's place in the engine's world
    def _robot_root(self) -> FloorPose:
        """(x m, y m, heading rad) of the robot's pelvis in the simulator's world."""
        state = self.sim.observe()
        R = np.asarray(rot.quat_wxyz_to_matrix(np.asarray(state.base_quat_wxyz, np.float64)))
        return float(state.base_pos_m[0]), float(state.base_pos_m[1]), yaw_of(R)

    def _tie_root(self, t_s: float) -> None:
        """Tie the engine's world to the simulator's where the plan's body and the robot stand now;
        forecasting from the robot's path, the two are then one world for the tracker's walks too."""
        self._root_tie = (body_root(*self.engine.pose_at(t_s)), self._robot_root())
        if self.config.forecast_from_robot:
            self.tracker.reference_to_sim = self._engine_to_sim

    def _engine_to_sim(self, pose: FloorPose) -> FloorPose:
        """A pose on the floor of the engine's world, in the simulator's (through the tie)."""
        body0, robot0 = self._root_tie
        return floor_compose(robot0, floor_relative(body0, pose))

    def robot_in_engine_world(self) -> FloorPose | None:
        """Where the robot's pelvis is (x m, y m, heading rad) in the engine's world, through the
        tie made at the start, at each reset and after each fall (None before the start)."""
        if self._root_tie is None:
            return None
        body0, robot0 = self._root_tie
        return floor_compose(body0, floor_relative(robot0, self._robot_root()))

    def _executed_root(self) -> FloorPose | None:
        """The robot's place for the engine's executed past; None when the session forecasts
        from the plans (forecast_from_robot off)."""
        return self.robot_in_engine_world() if self.config.forecast_from_robot else None

    # -- the control loop
    def _control_loop(self) -> None:
        try:
            while not self._stop.is_set():
                self._tick()
        except BaseException as error:  # the loop's death must be visible, not silent
            self._failed = error
            log.exception("the control loop stopped")
            self.say(f"the control loop stopped: {type(error).__name__}: {error}")
        finally:
            self.sim.close()

    def _tick(self) -> None:
        if self._reset_requested.is_set():
            self._reset_requested.clear()
            self.engine.reset(self.clock_s)
            self.tracker.reset(self.engine.joints_at)
            self._tie_root(self.clock_s)
            self._next_camera_s = self.clock_s
            self.say("reset: standing, idle prompt")
        if self._release_requested.is_set():
            self._release_requested.clear()
            self.tracker.release(self.engine.joints_at)
        t = self.clock_s
        self.engine.advance(t, body_root=self._executed_root())
        if self.config.lockstep:
            self.engine.wait_idle()
        if self.source_spec.kind == "sim" and t >= self._next_camera_s - 1e-9:
            size = self.config.camera_size_px
            image = self.sim.render_head_camera(size, size)
            pose7 = self.sim.head_camera_pose()
            self.engine.ego.push_frame(t, image)
            if self.config.lockstep:  # every frame is encoded before a re-plan can read the buffer
                self.engine.ego.wait_idle()
            self.latest_ego = (t, image)
            if self.recorder is not None:
                self.recorder.ego_frame(t, image, pose7)
            self._next_camera_s += 1.0 / self.config.camera_fps
        report = self.tracker.tick(self.engine.joints_at)
        self.ticks += 1
        self._ticks.append((time.perf_counter(), self.clock_s))
        self._report_hold()
        if report.fell is not None:
            self.say(f"fall at t={report.fell.time_s:.1f} s ({report.fell.reason}); the robot restarts standing")
            self.tracker.reset(self.engine.joints_at)
            self._tie_root(self.clock_s)  # the robot starts again where the simulation puts it, the plan goes on
        if t >= self._next_frame_s - 1e-9 or report.fell is not None:
            self.latest_frame = self._frame(t, fallen=report.fell is not None)
            self._next_frame_s = max(self._next_frame_s + 1.0 / FRAME_FPS, t - 0.1)
        if self.tracker.walking_reference and not self.walk_warned:
            self.walk_warned = True
            self.say("the motion walks; live stepping is off (LiveConfig.stepping), so the robot keeps its "
                     "feet planted and follows it in place")
        recorder = self.recorder
        if recorder is not None and t >= self._next_record_s - 1e-9:
            recorder.motion(t, *self.engine.pose_at(t), self.engine.joints_at(t))
            recorder.robot_state(t, self.sim.observe())
            if self.sim.object_names:
                recorder.scene_poses(t, self.sim.object_poses())
            self._next_record_s = max(self._next_record_s + 1.0 / 30.0, t - 0.1)
