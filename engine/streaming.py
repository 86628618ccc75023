"""The streaming engine: a rolling egocentric buffer and a planner that keeps a motion plan
ahead of the clock, re-planning incrementally.

    engine = StreamingEngine(ModelProcess(shipped_checkpoint_dir()))   # or InProcessModel(load_checkpoint(...))
    engine.start(now_s=0.0)             # the first plan: generation from the idle prompt
    engine.prompt("wave your right hand")   # re-plans at once
    every control tick:  engine.advance(t_s); joints = engine.joints_at(t_s)   # (24, 3) SMPL joints, world
    engine.close()

The clock is the caller's (simulated seconds); the engine never reads the wall clock for
the motion. `advance(t_s)` records the executed motion (what the active plan said at each
30 fps frame) and asks for a re-plan every `replan_every_s` and at once on a new prompt.

A new prompt is answered by the generation task (engine.tasks) anchored at the body's
current place and heading (the canonical frame of its current pose) and shown the last
second of ego frames; the joints cross-fade into it over `prompt_blend_s`. (Forecasting
from the executed past under a new prompt mostly continues the past: the model learned
that a window's caption describes its visible past too, measured in the tests.) Every
later re-plan, every `replan_every_s` once the generated motion has run for the 2 s a
forecast shows (an earlier forecast would see mostly the motion before the prompt and
continue that), is the forecasting task: the last 2 s of executed motion are visible and
held, with the ego frames of those 2 s, and what follows is generated under the same
prompt, so motion continues without a jump; the joints blend from the old plan to the
new over `blend_s` to hide what the model's latency let drift. In `mimic` mode each
re-plan first reconstructs the wearer's body over the buffered head poses (masked where
the source has none) and ego frames, then forecasts from the last 2 s of that
reconstruction: the plan is ahead of the stream by the forecast, which hides the
pipeline's latency.

The model (engine.model_process) runs in a process of its own in the live app, so the
control loop's Python and the model's never wait for one interpreter lock; the planner
thread here only builds requests and waits on the model. Egocentric frames are encoded
once, when pushed, by the same model, from the buffer's own thread. The generation that
answers a prompt covers `answer_s` (3 s) and each forecast `forecast_window_s` (5 s):
the model computes only the frames asked for, so a shorter window is a faster answer.
Everything the engine does is reported to subscribers (`plan_listeners`,
`error_listeners`), which the recorder, the Zenoh bridge and the view use.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import queue
import threading
import time
import unicodedata
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from engine import skeleton as sk
from engine.data.clip import Clip
from engine.errors import EgoPriMoError
from engine.generate import INTERACTIVE_SAMPLER, GenerateError, GenerationCancelled, SamplerSetting
from engine.model_process import PlanningModel
from engine.motion import FloorPose, moved_to_root
from engine.tasks import MOTION_FPS, forecast_frames

log = logging.getLogger(__name__)

MODES = ("generate", "mimic")
MAX_HEAD_DISTANCE_M = 100.0  # a head pose farther than this from the origin (any axis) is refused


class StreamError(EgoPriMoError, ValueError):
    """A request the streaming engine refuses (the message says why); nothing changes."""


class PromptError(StreamError):
    """An empty, overlong or unreadable prompt."""


class StreamWaiting(StreamError):
    """Not enough input yet for this re-plan (mimic's first 2 s); the plan goes on, quietly."""


@dataclass(frozen=True)
class StreamConfig:
    """How the engine plans. Times in seconds of the caller's clock."""

    replan_every_s: float = 0.5  # re-plan this often (and at once on a new prompt)
    blend_s: float = 0.25  # cross-fade from the old plan to the new (re-plans under the same prompt)
    prompt_blend_s: float = 0.6  # cross-fade into the generation that answers a new prompt
    # a prompt not followed by another for this long (wall s) cancels a plan in flight for an earlier one
    prompt_quiet_s: float = 0.1
    buffer_s: float = 8.0  # egocentric frames, head poses and executed motion kept
    answer_s: float = 3.0  # the generation answering a prompt covers this much (the first forecast comes 2 s in)
    forecast_window_s: float = 5.0  # each forecast: the 2 s of executed past shown + 3 s ahead
    idle_prompt: str = "stand still"  # what the body does before the first prompt and after /reset
    max_prompt_chars: int = 300
    sampler: SamplerSetting = INTERACTIVE_SAMPLER["forecast"]
    recon_sampler: SamplerSetting = INTERACTIVE_SAMPLER["recon"]
    seed: int = 0  # re-plan k samples with seed + k: a scripted run is repeatable
    torch_threads: int | None = 1  # the model gets about one core; None leaves torch's setting

    def __post_init__(self):
        for name in ("replan_every_s", "buffer_s", "answer_s"):
            if not getattr(self, name) > 0:
                raise StreamError(f"StreamConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("blend_s", "prompt_blend_s", "prompt_quiet_s"):
            if getattr(self, name) < 0:
                raise StreamError(f"StreamConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.buffer_s < forecast_frames(240) / MOTION_FPS:
            raise StreamError(f"StreamConfig.buffer_s must hold the forecast's 2 s of past, got {self.buffer_s}")
        shown_s = forecast_frames(240) / MOTION_FPS
        if self.forecast_window_s < shown_s + 2 * self.replan_every_s:
            raise StreamError(f"StreamConfig.forecast_window_s must cover the {shown_s:g} s shown and two re-plan "
                              f"intervals ahead, got {self.forecast_window_s}")
        if self.max_prompt_chars < 1:
            raise StreamError(f"StreamConfig.max_prompt_chars must be >= 1, got {self.max_prompt_chars}")


def check_prompt(text: object, max_chars: int) -> str:
    """The prompt as the model gets it: whitespace collapsed, control characters refused."""
    if not isinstance(text, str):
        raise PromptError(f"a prompt is text, got {type(text).__name__}")
    cleaned = " ".join(text.split())
    if not cleaned:
        raise PromptError("empty prompt: say what the body should do, e.g. 'wave your right hand'")
    if len(cleaned) > max_chars:
        raise PromptError(f"prompt too long: {len(cleaned)} characters, the limit is {max_chars}")
    bad = [c for c in cleaned if unicodedata.category(c)[0] == "C"]
    if bad:
        raise PromptError(f"the prompt holds control characters ({', '.join(repr(c) for c in bad[:3])}); "
                          "send plain text")
    return cleaned


# ----------------------------------------------------------------------------- plans


@dataclass(frozen=True)
class MotionPlan:
    """SMPL motion on the caller's clock: frame k is at start_s + k / fps (world frame, m).
    Past its last frame the plan holds that frame."""

    start_s: float
    fps: float
    pose_aa: np.ndarray  # (T, 24, 3) axis-angle
    trans: np.ndarray  # (T, 3) m
    joints: np.ndarray  # (T, 24, 3) m, world
    prompt: str
    task: str  # "gen", "forecast", "mimic" or "hold"
    index: int = 0  # 0 for the first plan, then one more per re-plan
    latency_s: float = 0.0  # wall-clock seconds from the request to the plan
    requested_s: float = 0.0  # the clock when it was asked for
    blend_s: float = 0.0  # cross-fade from the plan before it

    @property
    def n_frames(self) -> int:
        return len(self.joints)

    def frame_index(self, t_s: float) -> int:
        """The frame at or just before t_s (clamped to the plan)."""
        return int(np.clip(math.floor((t_s - self.start_s) * self.fps + 1e-6), 0, self.n_frames - 1))

    def joints_at(self, t_s: float) -> np.ndarray:
        """(24, 3) joints at t_s, linear between frames."""
        u = float(np.clip((t_s - self.start_s) * self.fps, 0.0, self.n_frames - 1))
        k = min(int(u), self.n_frames - 2) if self.n_frames > 1 else 0
        a = u - k if self.n_frames > 1 else 0.0
        return self.joints[k] if a == 0.0 else (1 - a) * self.joints[k] + a * self.joints[k + 1]


def plan_from_clip(clip: Clip, start_s: float, prompt: str, task: str, index: int = 0,
                   latency_s: float = 0.0, requested_s: float = 0.0, blend_s: float = 0.0) -> MotionPlan:
    pose = np.asarray(clip.pose_aa, np.float64)
    trans = np.asarray(clip.trans, np.float64)
    joints = sk.joints_from_pose(pose, trans)
    return MotionPlan(start_s, float(clip.fps), pose, trans, joints, prompt, task, index, latency_s, requested_s,
                      blend_s)


def hold_plan(pose_aa: np.ndarray, trans: np.ndarray, t_s: float, prompt: str, index: int) -> MotionPlan:
    """One frame held: the /stop plan."""
    pose = np.asarray(pose_aa, np.float64)[None]
    trans = np.asarray(trans, np.float64)[None]
    return MotionPlan(t_s, MOTION_FPS, pose, trans, sk.joints_from_pose(pose, trans), prompt, "hold", index)


# ----------------------------------------------------------------------------- the egocentric buffer


class EgoBuffer:
    """The last `span_s` seconds of egocentric frames, as encoder features (each frame
    encoded once, on the buffer's thread, in the order pushed), and of head poses.

    push_frame(t_s, image) takes (H, W, 3) uint8 RGB (`encode` turns it into features);
    push_head(t_s, pose7) a camera position (m) + quat wxyz, OpenCV axes. Each frame must come
    after the one before (a re-plan reads the frames as a strictly increasing time line), and
    each head pose within MAX_HEAD_DISTANCE_M of the origin; StreamError otherwise, and
    nothing changes. Frames arriving faster than the encoder keeps up with are dropped
    (oldest first) beyond `max_pending`; `dropped` counts them."""

    def __init__(self, span_s: float, encode: Callable[[np.ndarray], np.ndarray], max_pending: int = 8):
        self.span_s = float(span_s)
        self._encode = encode  # (H, W, 3) uint8 RGB -> (1280,) features, or (g, g, 1280) cells (a grid model)
        self._lock = threading.Lock()
        self._frames: collections.deque[tuple[float, np.ndarray]] = collections.deque()
        self._heads: collections.deque[tuple[float, np.ndarray]] = collections.deque()
        self._pending: queue.Queue = queue.Queue()
        self._max_pending = int(max_pending)
        self._last_frame_s = -math.inf  # the time of the last frame pushed (in order, before encoding)
        self.encoded = 0
        self.dropped = 0
        self.encode_times_s: collections.deque[float] = collections.deque(maxlen=200)
        self._thread = threading.Thread(target=self._run, name="ego-encoder", daemon=True)
        self._closed = False
        self._thread.start()

    def push_frame(self, t_s: float, image: np.ndarray) -> None:
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise StreamError(f"an egocentric frame is (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
        with self._lock:
            if not float(t_s) > self._last_frame_s:
                raise StreamError(f"an egocentric frame at t={float(t_s):.3f} s comes after the last one "
                                  f"(t={self._last_frame_s:.3f} s) or not at all; it was refused")
            self._last_frame_s = float(t_s)
        while self._pending.qsize() >= self._max_pending:
            try:
                self._pending.get_nowait()
                self._pending.task_done()
                self.dropped += 1
            except queue.Empty:
                break
        self._pending.put((float(t_s), image))

    def push_features(self, t_s: float, features: np.ndarray) -> None:
        """A frame already encoded (a recorded session, a clip's cached features): (1280,), or
        (g, g, 1280) cells for a model with image_grid g."""
        with self._lock:
            self._frames.append((float(t_s), np.asarray(features, np.float32)))
            self._trim(self._frames, float(t_s))

    def push_head(self, t_s: float, pose7: np.ndarray) -> None:
        pose7 = np.asarray(pose7, np.float64).reshape(-1)
        if pose7.shape != (7,) or not np.isfinite(pose7).all():
            raise StreamError(f"a head pose is 7 finite numbers (position m, quat wxyz), got {pose7.tolist()[:8]}")
        if np.abs(pose7[:3]).max() > MAX_HEAD_DISTANCE_M:
            raise StreamError(f"a head pose at [{', '.join(f'{v:.4g}' for v in pose7[:3])}] m is beyond "
                              f"{MAX_HEAD_DISTANCE_M:g} m of the origin; it was refused")
        if abs(float(np.linalg.norm(pose7[3:])) - 1.0) > 1e-3:
            raise StreamError(f"a head pose's quaternion must be a unit one, got norm {np.linalg.norm(pose7[3:]):.4g}")
        with self._lock:
            self._heads.append((float(t_s), pose7))
            self._trim(self._heads, float(t_s))

    def frames_between(self, t0_s: float, t1_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(N,) times and (N, 1280) (or (N, g, g, 1280)) features of the encoded frames with t0 <= t <= t1."""
        with self._lock:
            items = [(t, f) for t, f in self._frames if t0_s - 1e-6 <= t <= t1_s + 1e-6]
        if not items:
            return np.zeros(0, np.float32), np.zeros((0, 0), np.float32)
        return np.array([t for t, _ in items], np.float64), np.stack([f for _, f in items])

    def heads_at(self, times_s: np.ndarray) -> np.ndarray | None:
        """(T, 7) the head pose nearest each time (None unless the poses cover the span to 0.2 s)."""
        with self._lock:
            heads = list(self._heads)
        if not heads:
            return None
        t = np.array([h[0] for h in heads])
        if times_s[0] < t[0] - 0.2 or times_s[-1] > t[-1] + 0.2:
            return None
        idx = np.clip(np.searchsorted(t, times_s), 0, len(t) - 1)
        prev = np.clip(idx - 1, 0, len(t) - 1)
        nearest = np.where(np.abs(t[prev] - times_s) < np.abs(t[idx] - times_s), prev, idx)
        return np.stack([heads[i][1] for i in nearest])

    def clear(self) -> None:
        with self._lock:
            self._frames.clear()
            self._heads.clear()
            self._last_frame_s = -math.inf

    def wait_idle(self, timeout_s: float = 10.0) -> bool:
        """Block until every pushed frame is encoded (tests, replays)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._pending.unfinished_tasks == 0:
                return True
            time.sleep(0.005)
        return False

    def close(self) -> None:
        self._closed = True
        self._pending.put(None)
        self._thread.join(timeout=5.0)

    def _trim(self, items: collections.deque, now_s: float) -> None:
        while items and items[0][0] < now_s - self.span_s:
            items.popleft()

    def _run(self) -> None:
        while True:
            item = self._pending.get()
            try:
                if item is None or self._closed:
                    return
                t_s, image = item
                started = time.perf_counter()
                pooled = self._encode(image)
                self.encode_times_s.append(time.perf_counter() - started)
                self.push_features(t_s, pooled)
                self.encoded += 1  # counted once it is in the buffer
            except Exception as error:  # a bad frame must not stop the stream
                log.warning("ego buffer: could not encode a frame: %s", error)
            finally:
                self._pending.task_done()


# ----------------------------------------------------------------------------- status


@dataclass(frozen=True)
class EngineStatus:
    mode: str
    prompt: str
    holding: bool
    replans: int
    last_replan_s: float  # wall-clock latency of the last re-plan
    median_replan_s: float  # over the last 50
    steps: int
    errors: int
    cancelled: int  # re-plans dropped in flight because a prompt, /stop or /reset made them stale
    last_error: str
    prompt_to_motion_s: float  # wall-clock seconds from the last prompt to the plan answering it


# ----------------------------------------------------------------------------- the engine


class StreamingEngine:
    """Keeps a motion plan ahead of the caller's clock (see the module doc). Thread-safe:
    the control loop calls `advance` and `joints_at`; the REPL, the Zenoh bridge and the
    view call `prompt`, `hold`, `reset`, `set_mode`, `set_steps` and `status`."""

    def __init__(self, model: PlanningModel, config: StreamConfig = StreamConfig(), mode: str = "generate"):
        if mode not in MODES:
            raise StreamError(f"unknown mode {mode!r}; the modes are {list(MODES)}")
        max_s = model.model_config.t_max / MOTION_FPS
        for name in ("answer_s", "forecast_window_s"):
            if getattr(config, name) > max_s + 1e-9:
                raise StreamError(f"StreamConfig.{name} is {getattr(config, name)} s; the model's window is {max_s:g} s")
        self.model = model  # the engine owns it: close() closes it
        self.config = config
        self.mode = mode
        self.ego = EgoBuffer(config.buffer_s, model.encode_image)
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self._prompt = config.idle_prompt
        self._steps = config.sampler.steps
        self._active: MotionPlan | None = None
        self._previous: MotionPlan | None = None
        self._switch_s = -math.inf
        self._holding = False
        self._now_s = 0.0
        self._next_replan_s = math.inf
        self._replan_now = False
        self._fresh_prompt = False  # the next re-plan answers a new prompt (generation, not forecasting)
        self._prompt_wall_s = math.nan  # perf_counter() of the last prompt
        self._prompt_to_motion_s = math.nan
        self._plans_made = 0
        self._in_flight = False  # the planner is making a plan (wait_idle)
        self._in_flight_answers_prompt = False  # ... and that plan answers a prompt (a new prompt lets it finish)
        self._in_flight_prompt = ""
        self._last_prompt_wall_s = -math.inf  # perf_counter() of the last prompt (the quiet time counts from it)
        self._answer_cancellable = True  # no answer was cancelled for quiet since the last answer installed
        self._executed: collections.deque[tuple[int, np.ndarray, np.ndarray]] = collections.deque(
            maxlen=int(config.buffer_s * MOTION_FPS))  # (frame, pose_aa, trans) as followed
        self._latencies: collections.deque[float] = collections.deque(maxlen=50)
        self._errors = 0
        self._cancelled = 0
        self._last_error = ""
        self._closed = False
        self._thread: threading.Thread | None = None
        self.plan_listeners: list[Callable[[MotionPlan], None]] = []
        self.error_listeners: list[Callable[[str], None]] = []

    # -- life cycle
    def start(self, now_s: float = 0.0) -> MotionPlan:
        """Make the first plan (generation from the idle prompt, at the world origin; this
        blocks for one model call) and start the planner thread."""
        if self.config.torch_threads is not None:
            torch.set_num_threads(int(self.config.torch_threads))
        with self._lock:
            self._now_s = float(now_s)
        plan = self._first_plan(float(now_s))
        self._install(plan)
        self._thread = threading.Thread(target=self._run, name="planner", daemon=True)
        self._thread.start()
        return plan

    def __enter__(self) -> StreamingEngine:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=30.0)
        self.ego.close()
        self.model.close()

    # -- the control loop's side
    def advance(self, t_s: float, body_root: FloorPose | None = None) -> None:
        """The clock moved to t_s: record the executed frames, wake the planner when due.

        body_root: where the body that follows the plans really is now, (x m, y m, heading
        rad) of its pelvis in the engine's world (engine.motion.body_root), when it is not
        where the plan put it (the live robot walks at its own pace, and turns at its own):
        the frames recorded now are the plan's posture at that place and heading, so the
        forecasts and the prompts' answers go on from where the body is. None: the plan's."""
        with self._lock:
            self._now_s = max(self._now_s, float(t_s))
            plan = self._active
            if plan is None:
                return
            k_now = int(math.floor(self._now_s * MOTION_FPS + 1e-6))
            k_last = self._executed[-1][0] if self._executed else k_now - 1
            for k in range(max(k_last + 1, k_now - self._executed.maxlen), k_now + 1):
                i = plan.frame_index(k / MOTION_FPS)
                pose, trans = plan.pose_aa[i], plan.trans[i]
                if body_root is not None:
                    pose, trans = moved_to_root(pose, trans, body_root)
                self._executed.append((k, pose, trans))
            if not self._holding and self._now_s >= self._next_replan_s:
                self._wake.notify_all()
            superseded = (self._in_flight_answers_prompt and self._answer_cancellable
                          and self._in_flight_prompt != self._prompt
                          and time.perf_counter() - self._last_prompt_wall_s >= self.config.prompt_quiet_s)
            if superseded:
                self._answer_cancellable = False
        if superseded:  # the prompts stopped coming: the plan for an earlier one need not finish
            self.model.cancel()

    def joints_at(self, t_s: float) -> np.ndarray:
        """(24, 3) SMPL joints (m, world) the body should be at at t_s."""
        with self._lock:
            active, previous, switch_s = self._active, self._previous, self._switch_s
        if active is None:
            raise StreamError("the engine has no plan yet: call start() first")
        joints = active.joints_at(t_s)
        if previous is not None and active.blend_s > 0 and t_s < switch_s + active.blend_s:
            w = float(np.clip((t_s - switch_s) / active.blend_s, 0.0, 1.0))
            w = w * w * (3 - 2 * w)
            joints = (1 - w) * previous.joints_at(t_s) + w * joints
        return joints

    def pose_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The active plan's SMPL frame at t_s: pose_aa (24, 3) rad and trans (3,) m (what is recorded)."""
        with self._lock:
            plan = self._active
        if plan is None:
            raise StreamError("the engine has no plan yet: call start() first")
        i = plan.frame_index(t_s)
        return plan.pose_aa[i], plan.trans[i]

    @property
    def replan_due(self) -> bool:
        """The clock has reached the next re-plan, or a prompt asked for one: a caller that
        steps the clock itself (tests, reproducible benches) waits for that plan."""
        with self._lock:
            return not self._holding and (self._replan_now or self._now_s >= self._next_replan_s)

    @property
    def plan(self) -> MotionPlan | None:
        with self._lock:
            return self._active

    # -- commands (REPL, Zenoh, view)
    def prompt(self, text: object) -> str:
        """A new prompt: re-plan at once. Returns the prompt as the model gets it.

        A forecast in flight (for the old prompt) is cancelled: the answer need not wait for
        it. A plan in flight that answers an earlier prompt is cancelled only once no other
        prompt has come for `prompt_quiet_s` (advance() checks), and at most once between
        two answers installed; otherwise it finishes and is installed, and the latest prompt
        is planned right after it. So under a stream of prompts (a flood, at any rate) plans
        keep completing, and the last prompt is answered about prompt_quiet_s + one plan
        after the stream ends, instead of each prompt cancelling the one before and none
        arriving."""
        cleaned = check_prompt(text, self.config.max_prompt_chars)
        with self._lock:
            self._prompt = cleaned
            self._holding = False
            self._replan_now = True
            self._fresh_prompt = True
            self._prompt_wall_s = self._last_prompt_wall_s = time.perf_counter()
            answering = self._in_flight and self._in_flight_answers_prompt
            self._wake.notify_all()
        if not answering:
            self.model.cancel()
        return cleaned

    def hold(self) -> None:
        """Hold the current pose (no re-plans) until the next prompt."""
        self.model.cancel()
        with self._lock:
            self._holding = True
            if self._executed:
                _, pose, trans = self._executed[-1]
            else:
                i = self._active.frame_index(self._now_s)
                pose, trans = self._active.pose_aa[i], self._active.trans[i]
            self._plans_made += 1
            plan = hold_plan(pose, trans, self._now_s, self._prompt, self._plans_made)
        self._install(plan)

    def reset(self, now_s: float) -> MotionPlan:
        """Forget the past (buffer, executed motion), back to the idle prompt from a fresh
        first plan at the origin (after the simulation resets)."""
        self.model.cancel()
        with self._lock:
            self._prompt = self.config.idle_prompt
            self._holding = False
            self._executed.clear()
            self._now_s = float(now_s)
            self._previous = None
        self.ego.clear()
        plan = self._first_plan(float(now_s))
        self._install(plan, blend=False)
        return plan

    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise StreamError(f"unknown mode {mode!r}; the modes are {', '.join(MODES)}")
        with self._lock:
            self.mode = mode
            self._replan_now = True
            self._wake.notify_all()
        self.model.cancel()

    def set_steps(self, steps: object) -> int:
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or not 1 <= int(steps) <= 100:
            raise StreamError(f"sampler steps must be an integer from 1 to 100, got {steps!r}")
        with self._lock:
            self._steps = int(steps)
        return int(steps)

    def status(self) -> EngineStatus:
        with self._lock:
            lat = list(self._latencies)
            return EngineStatus(
                mode=self.mode, prompt=self._prompt, holding=self._holding, replans=self._plans_made,
                last_replan_s=lat[-1] if lat else float("nan"),
                median_replan_s=float(np.median(lat)) if lat else float("nan"), steps=self._steps,
                errors=self._errors, cancelled=self._cancelled, last_error=self._last_error,
                prompt_to_motion_s=self._prompt_to_motion_s)

    def wait_idle(self, timeout_s: float = 60.0) -> bool:
        """Block until no re-plan is due or in flight (False on timeout). A caller that steps
        the clock itself and waits here at every step (a lockstep session) gets every plan
        at the same clock time, run after run: what it does is then repeatable."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self._in_flight or (not self._holding and (self._replan_now or self._now_s >= self._next_replan_s)):
                left = deadline - time.monotonic()
                if left <= 0 or self._closed:
                    return False
                self._wake.wait(min(left, 0.1))
            return True

    def wait_for_plan(self, after_index: int, timeout_s: float = 30.0) -> MotionPlan | None:
        """Block until a plan with index > after_index is active (tests, scripted runs)."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self._active is None or self._active.index <= after_index:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._wake.wait(left)
            return self._active

    # -- planning
    def _first_plan(self, now_s: float) -> MotionPlan:
        setting = self.config.sampler
        started = time.perf_counter()
        clip = self.model.generate(self._prompt, None, task="gen", steps=self._steps, sampler=setting.sampler,
                                   seed=self.config.seed, guidance=setting.guidance, duration_s=self.config.answer_s)
        with self._lock:
            self._plans_made += 1
            index = self._plans_made
        return plan_from_clip(clip, now_s, self._prompt, "gen", index, time.perf_counter() - started, now_s)

    def _install(self, plan: MotionPlan, blend: bool = True) -> None:
        with self._lock:
            if self._closed:
                return
            if plan.task == "gen" and self._active is not None:
                # a generation does not continue the past: it starts when it arrives, not when asked for
                plan = dataclasses.replace(plan, start_s=self._now_s)
            self._previous = self._active if blend else None
            self._active = plan
            self._switch_s = self._now_s
            wait_s = self.config.replan_every_s
            if plan.task == "gen":  # forecast only once the past it shows is this plan's motion
                wait_s = max(wait_s, forecast_frames(self.model.model_config.t_max) / MOTION_FPS)
            self._next_replan_s = self._now_s + wait_s
            if plan.task != "hold":
                self._latencies.append(plan.latency_s)
            if plan.task == "gen":
                self._answer_cancellable = True
            if plan.task == "gen" and plan.prompt == self._prompt and math.isfinite(self._prompt_wall_s):
                self._prompt_to_motion_s = time.perf_counter() - self._prompt_wall_s
                self._prompt_wall_s = math.nan
            self._wake.notify_all()
        for listener in list(self.plan_listeners):
            try:
                listener(plan)
            except Exception as error:
                log.warning("a plan listener failed: %s", error)

    def _report(self, message: str) -> None:
        with self._lock:
            self._errors += 1
            self._last_error = message
        log.warning(message)
        for listener in list(self.error_listeners):
            try:
                listener(message)
            except Exception as error:
                log.warning("an error listener failed: %s", error)

    def _run(self) -> None:
        while True:
            with self._lock:
                while not self._closed and (self._holding or not (
                        self._replan_now or self._now_s >= self._next_replan_s)):
                    self._wake.wait(0.1)
                if self._closed:
                    return
                self._replan_now = False
                request = self._request()
                self._in_flight = True
                self._in_flight_answers_prompt = request["fresh"] and request["mode"] == "generate"
                self._in_flight_prompt = request["prompt"]
            try:
                self._plan_request(request)
            finally:
                with self._lock:
                    self._in_flight = False
                    self._in_flight_answers_prompt = False
                    self._wake.notify_all()

    def _plan_request(self, request: dict) -> None:
        """Make the plan a request asks for and install it, or say why not (the planner thread)."""
        try:
            plan = self._replan(request)
        except StreamWaiting:
            with self._lock:
                self._next_replan_s = self._now_s + self.config.replan_every_s
            return
        except GenerationCancelled:  # a newer request made it stale; if it was not, ask again
            with self._lock:
                self._cancelled += 1
                if not self._holding and request["prompt"] == self._prompt and request["mode"] == self.mode:
                    self._replan_now = True
                    self._fresh_prompt |= request["fresh"]
            return
        except Exception as error:  # the planner must outlive any one bad re-plan
            if isinstance(error, (GenerateError, StreamError)):
                self._report(f"re-plan failed, the previous plan goes on: {error}")
            else:
                log.exception("re-plan crashed")
                self._report(f"re-plan crashed, the previous plan goes on: {type(error).__name__}: {error}")
            with self._lock:
                self._next_replan_s = self._now_s + self.config.replan_every_s
            return
        with self._lock:
            # a forecast for a prompt that has since changed is stale; a plan answering a prompt is
            # installed even if a newer one waits (it is planned next): see prompt()
            newer_prompt = self._replan_now and request["prompt"] != self._prompt
            stale = self._holding or (newer_prompt and plan.task != "gen")
        if not stale:
            self._install(plan)

    def _request(self) -> dict:
        """A snapshot of what the next plan is made from (under the lock)."""
        past = forecast_frames(self.model.model_config.t_max)
        frames = list(self._executed)[-past:]
        self._plans_made += 1
        fresh, self._fresh_prompt = self._fresh_prompt, False
        return dict(now_s=self._now_s, prompt=self._prompt, steps=self._steps, mode=self.mode,
                    executed=frames, index=self._plans_made, past=past, fresh=fresh)

    def _replan(self, request: dict) -> MotionPlan:
        started = time.perf_counter()
        setting = self.config.sampler
        seed = self.config.seed + request["index"]
        if request["mode"] == "generate" and request["fresh"]:
            anchor, start_s = self._anchor_clip(request)
            clip = self.model.generate(request["prompt"], anchor, task="gen", steps=request["steps"],
                                       sampler=setting.sampler, seed=seed, guidance=setting.guidance,
                                       duration_s=self.config.answer_s)
            return plan_from_clip(clip, start_s, request["prompt"], "gen", request["index"],
                                  time.perf_counter() - started, request["now_s"], self.config.prompt_blend_s)
        if request["mode"] == "mimic":
            past_clip, start_s = self._mimic_past(request)
        else:
            past_clip, start_s = self._executed_past(request)
        prompt = request["prompt"]
        if request["mode"] == "mimic" and prompt == self.config.idle_prompt:
            prompt = None  # mimic forecasts what the wearer does next, not "stand still"
        clip = self.model.generate(prompt, past_clip, task="forecast", steps=request["steps"],
                                   sampler=setting.sampler, seed=seed, guidance=setting.guidance,
                                   duration_s=self.config.forecast_window_s)
        task = "mimic" if request["mode"] == "mimic" else "forecast"
        return plan_from_clip(clip, start_s, request["prompt"], task, request["index"],
                              time.perf_counter() - started, request["now_s"], self.config.blend_s)

    def _anchor_clip(self, request: dict) -> tuple[Clip, float]:
        """The current pose held for 1 s, with the last second's ego frames: generation
        sees that second's frames and answers in the canonical frame of the current pose."""
        frames = request["executed"]
        if not frames:
            raise StreamError("no executed motion yet: advance() the clock before re-planning")
        k_now = frames[-1][0]
        n = int(round(MOTION_FPS))
        pose = np.repeat(frames[-1][1][None], n, 0)
        trans = np.repeat(frames[-1][2][None], n, 0)
        clip = Clip(fps=MOTION_FPS, pose_aa=pose.astype(np.float32), trans=trans.astype(np.float32))
        t_now = k_now / MOTION_FPS
        times, feats = self.ego.frames_between(t_now - 1.0 + 1e-3, t_now)
        if len(times):
            clip = clip.replace(ego_times_s=(times - (t_now - 1.0 + 1e-3)).astype(np.float32), ego_features=feats)
        return clip, t_now

    def _executed_past(self, request: dict) -> tuple[Clip, float]:
        """The last 2 s of executed motion (padded at its start with its first frame) and
        the ego frames of those 2 s, as the clip the forecast continues."""
        frames, past = request["executed"], request["past"]
        if not frames:
            raise StreamError("no executed motion yet: advance() the clock before re-planning")
        k_end = frames[-1][0]
        pose = np.stack([f[1] for f in frames])
        trans = np.stack([f[2] for f in frames])
        if len(frames) < past:
            pad = past - len(frames)
            pose = np.concatenate([np.repeat(pose[:1], pad, 0), pose])
            trans = np.concatenate([np.repeat(trans[:1], pad, 0), trans])
        start_s = (k_end - past + 1) / MOTION_FPS
        clip = Clip(fps=MOTION_FPS, pose_aa=pose.astype(np.float32), trans=trans.astype(np.float32))
        times, feats = self.ego.frames_between(start_s, k_end / MOTION_FPS)
        if len(times):
            clip = clip.replace(ego_times_s=(times - start_s).astype(np.float32), ego_features=feats)
        return clip, start_s

    def _mimic_past(self, request: dict) -> tuple[Clip, float]:
        """Mimic: reconstruct the wearer over the buffered head poses and ego frames (up to
        8 s), then hand the forecast its last 2 s."""
        past, now_s = request["past"], request["now_s"]
        t_max = self.model.model_config.t_max
        span = int(min(t_max, math.floor(self.config.buffer_s * MOTION_FPS)))
        k_end = int(math.floor(now_s * MOTION_FPS + 1e-6))
        times, _ = self.ego.frames_between(now_s - span / MOTION_FPS, now_s)
        if not len(times):
            raise StreamError("mimic needs egocentric frames: the source has sent none for the last seconds")
        k_first = max(k_end - span + 1, int(math.ceil(times[0] * MOTION_FPS - 1e-6)))
        if k_end - k_first + 1 < past:
            raise StreamWaiting("mimic waits for 2 s of the wearer's stream")
        frame_times = np.arange(k_first, k_end + 1) / MOTION_FPS
        heads = self.ego.heads_at(frame_times)  # None without head poses (a video): the model masks them
        start_s = float(frame_times[0])
        times, feats = self.ego.frames_between(start_s, float(frame_times[-1]))
        n = len(frame_times)
        rest_pose, rest_trans = sk.rest_pose_upright(n)  # not shown to the model (recon hides motion)
        clip = Clip(fps=MOTION_FPS, pose_aa=rest_pose.astype(np.float32), trans=rest_trans.astype(np.float32),
                    head_pose=None if heads is None else heads.astype(np.float32),
                    ego_times_s=(times - start_s).astype(np.float32), ego_features=feats)
        setting = self.config.recon_sampler
        recon = self.model.generate(None, clip, task="recon", steps=setting.steps, sampler=setting.sampler,
                                    seed=self.config.seed + request["index"], guidance=setting.guidance,
                                    duration_s=n / MOTION_FPS)
        last = slice(n - past, n)
        past_start_s = float(frame_times[n - past])
        keep = times >= past_start_s - 1e-6
        out = Clip(fps=MOTION_FPS, pose_aa=recon.pose_aa[last], trans=recon.trans[last],
                   head_pose=None if heads is None else heads[last].astype(np.float32),
                   ego_times_s=(times[keep] - past_start_s).astype(np.float32) if keep.any() else None,
                   ego_features=feats[keep] if keep.any() else None)
        return out, past_start_s

