"""Where a live session's egocentric input comes from (`egoprimo run --source ...`).

    sim              the simulated robot's head camera (default; rendered by the control loop)
    replay:F.npz     a clip (egoprimo's clip format: the synthetic world, importers), in real time
    replay:F.mcap    a recorded session's /ego/image and /ego/pose, in real time
    video:F          a video file through OpenCV, in real time (no head pose: the model masks it)
    webcam[:N]       camera N (default 0) through OpenCV (no head pose)
    zenoh            frames (JPEG) and head poses (JSON) put on egoprimo/<robot>/ego/frame and
                     .../ego/pose by another program (app.zenoh_bridge): external glasses, a camera

A replayed source loops at its end. Every source but `sim` and `zenoh` is read by a `SourceFeeder`
thread that pushes each frame into the engine's egocentric buffer when the session
clock reaches its time, so reading and decoding never hold up the control loop. Frames
are centre-cropped square and resized to the session's camera size (the synthetic
world's 128 x 128) on the way in. In `generate` mode the frames are what the model
"sees" (instead of the robot's own camera); in `mimic` mode the model reconstructs the
wearer from them (and the head poses, where the source has them) and the robot follows.
"""

from __future__ import annotations

import base64
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np

from engine.errors import EgoPriMoError

log = logging.getLogger(__name__)

SOURCE_FORMS = "sim, replay:F.npz (a clip), replay:F.mcap (a recorded session), video:F, webcam[:N] or zenoh"
REPLAY_FPS = 10.0  # egocentric frames per second pushed (the model's)


class SourceError(EgoPriMoError, ValueError):
    """An egocentric source that cannot be opened or read (the message says what it takes)."""


@dataclass(frozen=True)
class SourceSpec:
    kind: str  # "sim", "clip", "recording", "video", "webcam" or "zenoh"
    target: str = ""  # the file, or the camera index

    def __str__(self) -> str:
        if self.kind in ("sim", "zenoh"):
            return self.kind
        if self.kind == "webcam":
            return f"webcam:{self.target}"
        return f"{'video' if self.kind == 'video' else 'replay'}:{self.target}"


def parse_source(text: str) -> SourceSpec:
    """`--source` as typed -> SourceSpec; a file that is not there fails here."""
    text = (text or "").strip()
    kind, _, target = text.partition(":")
    if text in ("sim", "zenoh"):
        return SourceSpec(text)
    if kind == "webcam":
        index = target or "0"
        if not index.isdigit():
            raise SourceError(f"--source {text}: a webcam is webcam or webcam:N with N a camera number")
        return SourceSpec("webcam", index)
    if kind in ("replay", "video") and target:
        path = Path(target).expanduser()
        if not path.is_file():
            raise SourceError(f"--source {text}: no file at {path}")
        if kind == "video":
            return SourceSpec("video", str(path))
        if path.suffix == ".npz":
            return SourceSpec("clip", str(path))
        if path.suffix == ".mcap":
            return SourceSpec("recording", str(path))
        raise SourceError(f"--source {text}: replay takes a clip (.npz) or a recorded session (.mcap), "
                          f"got {path.suffix or 'no extension'}")
    raise SourceError(f"unknown source {text!r}; use {SOURCE_FORMS}")


# ----------------------------------------------------------------------------- streams


@dataclass
class EgoStream:
    """A source opened: frames (source time s, (H, W, 3) uint8 RGB) in time order, and the
    head poses (times (M,), (M, 7) position m + quat wxyz) where it has them."""

    name: str
    frames: Callable[[], Iterator[tuple[float, np.ndarray]]]  # a fresh iterator per pass
    head_times_s: np.ndarray | None = None
    head_poses: np.ndarray | None = None
    duration_s: float | None = None  # None: live (a webcam), no loop
    close: Callable[[], None] = lambda: None

    @property
    def has_head_pose(self) -> bool:
        return self.head_poses is not None and len(self.head_poses) > 0


def open_source(spec: SourceSpec, size_px: int = 128) -> EgoStream:
    """Open a non-sim source (SourceError naming what is wrong with it)."""
    if spec.kind == "clip":
        return _clip_stream(Path(spec.target), size_px)
    if spec.kind == "recording":
        return _recording_stream(Path(spec.target), size_px)
    if spec.kind in ("video", "webcam"):
        return _video_stream(spec, size_px)
    raise SourceError(f"the {spec.kind} source is not opened as a stream (the session renders it, or the Zenoh "
                      "bridge pushes it)")


def square(image: np.ndarray, size_px: int) -> np.ndarray:
    """Centre-crop square and resize: (H, W, 3) -> (size, size, 3) uint8."""
    h, w = image.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    crop = image[top:top + side, left:left + side]
    if side != size_px:
        crop = cv2.resize(crop, (size_px, size_px), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(crop, np.uint8)


def _clip_stream(path: Path, size_px: int) -> EgoStream:
    from engine.data.clip import read_clip
    from engine.errors import ClipFormatError

    try:
        clip = read_clip(path)
    except (ClipFormatError, OSError, ValueError) as error:
        raise SourceError(f"--source replay:{path}: {error}") from None
    if clip.ego_frames is None or clip.ego_times_s is None or len(clip.ego_frames) == 0 \
            or clip.ego_frames.shape[1] < 8:
        raise SourceError(f"--source replay:{path}: the clip has no egocentric frames to replay "
                          "(a motion-only clip; a clip from `egoprimo data synth` has them)")
    times = np.asarray(clip.ego_times_s, np.float64)
    frames = [square(f, size_px) for f in clip.ego_frames]
    head_times = np.arange(clip.n_frames) / clip.fps if clip.head_pose is not None else None
    return EgoStream(f"replay:{path}", lambda: iter(zip(times.tolist(), frames)), head_times,
                     None if clip.head_pose is None else np.asarray(clip.head_pose, np.float64),
                     duration_s=max(clip.n_frames / clip.fps, float(times[-1]) + 1.0 / REPLAY_FPS))


def _recording_stream(path: Path, size_px: int) -> EgoStream:
    from app.recording import RecordingError, read_recording

    try:
        recording = read_recording(path)
    except RecordingError as error:
        raise SourceError(f"--source replay:{path}: {error}") from None
    images = recording.topic("/ego/image")
    if not images:
        raise SourceError(f"--source replay:{path}: the recording holds no /ego/image frames")
    t0 = images[0][0]
    frames = []
    for t_s, payload in images:
        data = np.frombuffer(base64.b64decode(payload["data"]), np.uint8)
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
        if bgr is None:
            raise SourceError(f"--source replay:{path}: an /ego/image frame at {t_s:.2f} s is not a readable JPEG")
        frames.append((t_s - t0, square(bgr[..., ::-1], size_px)))
    poses = recording.topic("/ego/pose")
    head_times = head = None
    if poses:
        head_times = np.array([t - t0 for t, _ in poses])
        head = np.array([[p["pose"]["position"][k] for k in "xyz"]
                         + [p["pose"]["orientation"][k] for k in "wxyz"] for _, p in poses])
    return EgoStream(f"replay:{path}", lambda: iter(frames), head_times, head,
                     duration_s=frames[-1][0] + 1.0 / REPLAY_FPS)


def _video_stream(spec: SourceSpec, size_px: int) -> EgoStream:
    target = int(spec.target) if spec.kind == "webcam" else spec.target
    capture = cv2.VideoCapture(target)
    if not capture.isOpened():
        what = f"camera {target}" if spec.kind == "webcam" else f"{target} (not a video OpenCV can read)"
        raise SourceError(f"--source {spec}: could not open {what}")
    fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
    count = capture.get(cv2.CAP_PROP_FRAME_COUNT)
    lock = threading.Lock()
    live = spec.kind == "webcam"

    def frames() -> Iterator[tuple[float, np.ndarray]]:
        with lock:
            if not live:
                capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
        k, next_s, started = 0, 0.0, time.monotonic()
        while True:
            with lock:
                ok, bgr = capture.read()
            if not ok:
                return
            t_s = time.monotonic() - started if live else k / fps
            k += 1
            if t_s + 1e-6 >= next_s:  # down to 10 fps
                next_s += 1.0 / REPLAY_FPS
                yield t_s, square(bgr[..., ::-1], size_px)

    if not live:
        ok, _ = capture.read()
        if not ok:
            capture.release()
            raise SourceError(f"--source {spec}: the video has no frames OpenCV can decode")
    duration = None if live else (count / fps if count > 0 else None)
    return EgoStream(str(spec), frames, duration_s=duration, close=capture.release)


# ----------------------------------------------------------------------------- feeding the buffer


class SourceFeeder:
    """Pushes a stream into an EgoBuffer on the session clock, looping replays at their end.

    clock() -> the session clock (s). Frames go in at origin + their source time (the
    clock's when the feeder started, plus each pass's length), head poses at theirs;
    `on_frame(t_s, image, pose7 or None)` sees each frame pushed (the recorder)."""

    def __init__(self, stream: EgoStream, ego, clock: Callable[[], float],
                 on_frame: Callable[[float, np.ndarray, np.ndarray | None], None] | None = None,
                 say: Callable[[str], None] = log.info):
        self.stream = stream
        self.ego = ego
        self.clock = clock
        self.on_frame = on_frame
        self.say = say
        self.frames_pushed = 0
        self.last_pushed_s = -float("inf")  # the clock time of the last frame pushed
        self.passes = 0
        self.failed = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ego-source", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.stream.close()

    def _wait_for(self, t_s: float) -> bool:
        while self.clock() < t_s:
            if self._stop.wait(min(0.02, max(0.0, t_s - self.clock()))):
                return False
        return True

    def _run(self) -> None:
        try:
            origin = self.clock()
            head_k = 0
            while not self._stop.is_set():
                pushed_this_pass = 0
                for t_src, image in self.stream.frames():
                    t_s = origin + t_src
                    if not self._wait_for(t_s):
                        return
                    pose = None
                    if self.stream.has_head_pose:
                        times = self.stream.head_times_s
                        while head_k < len(times) and times[head_k] <= t_src + 1e-6:
                            self.ego.push_head(origin + times[head_k], self.stream.head_poses[head_k])
                            head_k += 1
                        pose = self.stream.head_poses[max(head_k - 1, 0)]
                    self.ego.push_frame(t_s, image)
                    self.frames_pushed += 1
                    self.last_pushed_s = t_s
                    pushed_this_pass += 1
                    if self.on_frame is not None:
                        self.on_frame(t_s, image, pose)
                self.passes += 1
                if self.stream.duration_s is None or pushed_this_pass == 0:
                    self.say(f"source {self.stream.name} ended")
                    return
                origin += self.stream.duration_s
                head_k = 0
                if self.passes == 1:
                    self.say(f"source {self.stream.name} reached its end; looping")
        except Exception as error:  # a broken source must not take the session down
            self.failed = f"{type(error).__name__}: {error}"
            log.exception("the egocentric source stopped")
            self.say(f"source {self.stream.name} stopped: {self.failed}")
