"""Session recordings: MCAP files with a JSON schema per channel (they open in Foxglove).

| topic              | schema                    | rate     | content                                              |
|--------------------|---------------------------|----------|------------------------------------------------------|
| /session           | egoprimo.Session          | once     | format, mode, source, start wall time                |
| /command           | egoprimo.Command          | as typed | the line, the answer, whether it was accepted        |
| /plan              | egoprimo.Plan             | per plan | index, task, prompt, start (clock s), latency        |
| /motion/smpl       | egoprimo.SmplFrame        | 30 Hz    | the SMPL pose the robot follows (axis-angle, m)      |
| /robot/state       | egoprimo.RobotState       | 30 Hz    | base pose, 29 joint angles (rad), foot contacts      |
| /ego/image         | foxglove.CompressedImage  | 10 Hz    | the head camera, JPEG                                |
| /ego/pose          | foxglove.PoseInFrame      | 10 Hz    | the head camera pose (world, OpenCV axes)            |
| /scene/description | egoprimo.SceneDescription | once     | the world: engine.scene_file's JSON (room, objects)  |
| /scene             | egoprimo.ScenePoses       | 30 Hz    | every scene object's pose: name -> xyz m + quat wxyz |

A recording made before the two /scene channels existed has neither and replays in the
empty room it was made in; an empty room's recording has a description and no /scene
messages.

On disk: magic, Header, the Schemas and Channels, then the Messages unchunked, in write
order. The recorder holds new records in memory and every `flush_every_s` (0.5 s of wall
time) appends them to the file in one write() together with an open tail (DataEnd, a
Footer with no summary, magic), then steps back so the next flush overwrites that tail. So
the file always ends in a valid MCAP tail: a run killed mid-recording (even by SIGKILL)
leaves a file that the standard seeking reader (`mcap.reader.make_reader`) reads
linearly up to its last flush, losing at most the last `flush_every_s` of messages.
`close()` (Ctrl-C, /record stop, the end of a run) replaces the open tail with the real
one: DataEnd, the summary (schemas, channels, statistics, summary offsets), Footer, magic.
`read_recording` tells the two apart (`complete`). What does not survive: a kill inside
the flush's write() itself (microseconds) can leave a torn tail that only `read_recording`
reads, and a power loss loses what the OS had not written back (nothing is fsynced).
Log times are the session clock (simulated seconds) in nanoseconds.
"""

from __future__ import annotations

import base64
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from engine.errors import EgoPriMoError

RECORDING_FORMAT = "egoprimo-session-v1"

_NUMBERS = {"type": "array", "items": {"type": "number"}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
SCHEMAS = {
    "egoprimo.Session": {"type": "object", "properties": {
        "format": {"type": "string"}, "mode": {"type": "string"}, "source": {"type": "string"},
        "started_unix_s": {"type": "number"}}},
    "egoprimo.Command": {"type": "object", "properties": {
        "time_s": {"type": "number"}, "line": {"type": "string"}, "answer": {"type": "string"},
        "ok": {"type": "boolean"}}},
    "egoprimo.Plan": {"type": "object", "properties": {
        "index": {"type": "integer"}, "task": {"type": "string"}, "prompt": {"type": "string"},
        "start_s": {"type": "number"}, "requested_s": {"type": "number"}, "latency_s": {"type": "number"},
        "n_frames": {"type": "integer"}}},
    "egoprimo.SmplFrame": {"type": "object", "properties": {
        "time_s": {"type": "number"}, "pose_aa": {**_NUMBERS, "description": "24 joints x axis-angle, rad"},
        "trans": {**_NUMBERS, "description": "m, world"},
        "joints": {**_NUMBERS, "description": "24 joints x xyz, m, world: what the robot follows (plans blended)"}}},
    "egoprimo.RobotState": {"type": "object", "properties": {
        "time_s": {"type": "number"}, "base_pos_m": _NUMBERS, "base_quat_wxyz": _NUMBERS,
        "joint_pos_rad": {**_NUMBERS, "description": "robot.g1.JOINT_NAMES order"},
        "foot_contact": {"type": "array", "items": {"type": "boolean"}}}},
    "egoprimo.SceneDescription": {"type": "object", "description": "engine.scene_file's egoprimo-scene-v1",
                                  "properties": {"format": {"type": "string"}, "room": {"type": "object"},
                                                 "objects": {"type": "array", "items": {"type": "object"}}}},
    "egoprimo.ScenePoses": {"type": "object", "properties": {
        "time_s": {"type": "number"},
        "objects": {"type": "object", "description": "object name (obj{i}_{kind}) -> [x, y, z] m + [w, x, y, z]",
                    "additionalProperties": _NUMBERS}}},
    # Foxglove's well-known schemas (JSON encoding: bytes as base64)
    "foxglove.CompressedImage": {"type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"}, "format": {"type": "string"}}},
    "foxglove.PoseInFrame": {"type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {
            "position": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
            "orientation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}}}}},
}
TOPICS = {
    "/session": "egoprimo.Session", "/command": "egoprimo.Command", "/plan": "egoprimo.Plan",
    "/motion/smpl": "egoprimo.SmplFrame", "/robot/state": "egoprimo.RobotState",
    "/ego/image": "foxglove.CompressedImage", "/ego/pose": "foxglove.PoseInFrame",
    "/scene/description": "egoprimo.SceneDescription", "/scene": "egoprimo.ScenePoses",
}


class RecordingError(EgoPriMoError, ValueError):
    """A recording that cannot be written or read (the message names the file)."""


def _ns(t_s: float) -> int:
    return max(0, int(round(float(t_s) * 1e9)))


def _stamp(t_s: float) -> dict:
    ns = _ns(t_s)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _open_tail() -> bytes:
    """DataEnd + a Footer saying "no summary" + magic: what ends the file between flushes."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import DataEnd, Footer
    from mcap.writer import MCAP0_MAGIC

    builder = RecordBuilder()
    DataEnd(data_section_crc=0).write(builder)  # 0: no CRC computed
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
    return builder.end() + MCAP0_MAGIC


class _TailedFile:
    """What the mcap Writer writes into: it keeps records in memory until `commit()`, which
    writes them at the end of the data on disk followed by `tail` in one write() and then
    steps back over the tail, so the next commit overwrites it and the file never ends
    mid-record. `tell()` is the offset in the file, as the Writer needs for its summary."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self._file = open(path, "wb", buffering=0)
        except OSError as error:
            raise RecordingError(f"cannot write the recording {path}: {error}") from error
        self._pending = bytearray()
        self._data_end_bytes = 0  # bytes of records on disk: where the tail starts

    def write(self, data: bytes) -> int:
        self._pending += data
        return len(data)

    def tell(self) -> int:
        return self._data_end_bytes + len(self._pending)

    def flush(self) -> None:
        """Nothing: only `commit()` touches the file (the Writer calls this from its own flush)."""

    def commit(self, tail: bytes) -> None:
        if not self._pending:
            return
        block = memoryview(bytes(self._pending) + tail)
        try:
            self._file.seek(self._data_end_bytes)
            while block:  # one write() on a regular file; the loop only guards a short write
                block = block[self._file.write(block):]
        except OSError as error:
            raise RecordingError(f"cannot write the recording {self.path}: {error}") from error
        self._data_end_bytes += len(self._pending)
        self._pending.clear()

    def close(self) -> None:
        """Drops a tail left past the data (the Writer's finish() wrote its own) and closes."""
        try:
            self._file.truncate(self._data_end_bytes)
            self._file.close()
        except OSError as error:
            raise RecordingError(f"cannot write the recording {self.path}: {error}") from error


class SessionRecorder:
    """Writes a session to `path` (see the module doc). Thread-safe enough for one writer
    thread per channel group: every write takes the recorder's lock. scene: the world
    (engine.scene.Scene), described once at the start; None: none is described."""

    def __init__(self, path: str | Path, mode: str = "generate", source: str = "sim", flush_every_s: float = 0.5,
                 jpeg_quality: int = 85, scene=None):
        import threading

        from mcap.writer import Writer

        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise RecordingError(f"a recording is an .mcap file, got {self.path}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _TailedFile(self.path)
        self._tail = _open_tail()
        self._lock = threading.Lock()
        self._writer = Writer(self._file, use_chunking=False)
        self._writer.start(profile="", library="egoprimo")
        self._channels = {}
        for topic, schema_name in TOPICS.items():
            schema_id = self._writer.register_schema(schema_name, "jsonschema",
                                                     json.dumps(SCHEMAS[schema_name]).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
        self._flush_every_s = float(flush_every_s)
        self._last_flush = time.monotonic()
        self._jpeg_quality = int(jpeg_quality)
        self._closed = False
        self.messages = 0
        self._write("/session", 0.0, {"format": RECORDING_FORMAT, "mode": mode, "source": source,
                                      "started_unix_s": time.time()})
        if scene is not None:
            from engine.scene_file import scene_to_dict

            self._write("/scene/description", 0.0, scene_to_dict(scene))
        self.flush()  # a valid MCAP file from the start

    # -- channels
    def command(self, t_s: float, line: str, answer: str, ok: bool) -> None:
        self._write("/command", t_s, {"time_s": t_s, "line": line, "answer": answer, "ok": bool(ok)})

    def plan(self, plan) -> None:
        if plan is None:
            return
        self._write("/plan", plan.start_s if plan.task == "hold" else plan.requested_s, {
            "index": plan.index, "task": plan.task, "prompt": plan.prompt, "start_s": plan.start_s,
            "requested_s": plan.requested_s, "latency_s": plan.latency_s, "n_frames": plan.n_frames})

    def motion(self, t_s: float, pose_aa: np.ndarray, trans: np.ndarray, joints: np.ndarray) -> None:
        self._write("/motion/smpl", t_s, {"time_s": t_s, "pose_aa": np.round(pose_aa, 6).reshape(-1).tolist(),
                                          "trans": np.round(trans, 6).reshape(-1).tolist(),
                                          "joints": np.round(joints, 5).reshape(-1).tolist()})

    def robot_state(self, t_s: float, state) -> None:
        self._write("/robot/state", t_s, {
            "time_s": t_s, "base_pos_m": np.round(state.base_pos_m, 6).tolist(),
            "base_quat_wxyz": np.round(state.base_quat_wxyz, 6).tolist(),
            "joint_pos_rad": np.round(state.joint_pos_rad, 6).tolist(),
            "foot_contact": [bool(c) for c in state.foot_contact]})

    def scene_poses(self, t_s: float, poses: dict[str, np.ndarray]) -> None:
        """The scene objects' poses: name -> (7,) position m + quat wxyz (SimulatedG1.object_poses)."""
        self._write("/scene", t_s, {"time_s": t_s, "objects": {name: np.round(pose, 6).tolist()
                                                               for name, pose in poses.items()}})

    def ego_frame(self, t_s: float, image_rgb: np.ndarray, pose7: np.ndarray | None) -> None:
        """One egocentric frame (JPEG) and, where the source has it, the camera's pose."""
        ok, jpeg = cv2.imencode(".jpg", np.ascontiguousarray(image_rgb[..., ::-1]),
                                [cv2.IMWRITE_JPEG_QUALITY, self._jpeg_quality])
        if not ok:
            raise RecordingError(f"could not JPEG-encode an ego frame of shape {image_rgb.shape}")
        self._write("/ego/image", t_s, {"timestamp": _stamp(t_s), "frame_id": "head_camera",
                                        "data": base64.b64encode(jpeg.tobytes()).decode("ascii"), "format": "jpeg"})
        if pose7 is None:
            return
        w, x, y, z = (float(v) for v in pose7[3:7])
        self._write("/ego/pose", t_s, {"timestamp": _stamp(t_s), "frame_id": "world", "pose": {
            "position": dict(zip("xyz", (float(v) for v in pose7[:3]))),
            "orientation": {"x": x, "y": y, "z": z, "w": w}}})

    # -- file
    def _write(self, topic: str, t_s: float, payload: dict) -> None:
        with self._lock:
            if self._closed:
                return
            ns = _ns(t_s)
            self._writer.add_message(self._channels[topic], ns, json.dumps(payload).encode(), ns)
            self.messages += 1
            if time.monotonic() - self._last_flush >= self._flush_every_s:
                self._file.commit(self._tail)
                self._last_flush = time.monotonic()

    def flush(self) -> None:
        """Puts every message written so far in the file, which stays a valid MCAP file."""
        with self._lock:
            if not self._closed:
                self._file.commit(self._tail)
                self._last_flush = time.monotonic()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()  # DataEnd, summary, Footer, magic: replaces the open tail
            self._file.commit(b"")
            self._file.close()


# ----------------------------------------------------------------------------- reading


@dataclass
class Recording:
    """A recording read back: per topic, (log time s, payload) in file order; `complete`
    is False for a killed run (the file was never closed, or ends mid-record), `problem` says which."""

    path: Path
    messages: dict[str, list[tuple[float, dict]]] = field(default_factory=dict)
    complete: bool = True
    problem: str = ""

    def topic(self, name: str) -> list[tuple[float, dict]]:
        return self.messages.get(name, [])

    @property
    def duration_s(self) -> float:
        times = [t for items in self.messages.values() for t, _ in items]
        return max(times) if times else 0.0

    def followed_joints(self) -> tuple[np.ndarray, np.ndarray]:
        """(times (T,), joints (T, 24, 3)): the SMPL joints the robot followed."""
        frames = self.topic("/motion/smpl")
        if not frames:
            raise RecordingError(f"{self.path} holds no /motion/smpl frames")
        return (np.array([p["time_s"] for _, p in frames]),
                np.array([p["joints"] for _, p in frames], np.float64).reshape(len(frames), 24, 3))

    def smpl_motion(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times (T,), pose_aa (T, 24, 3), trans (T, 3)) of /motion/smpl: the executed plan frames."""
        frames = self.topic("/motion/smpl")
        if not frames:
            raise RecordingError(f"{self.path} holds no /motion/smpl frames (was the session recorded for < 1/30 s?)")
        times = np.array([p["time_s"] for _, p in frames])
        pose = np.array([p["pose_aa"] for _, p in frames], np.float64).reshape(len(frames), 24, 3)
        trans = np.array([p["trans"] for _, p in frames], np.float64).reshape(len(frames), 3)
        return times, pose, trans

    def robot_joint_positions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(times, base_pos (T, 3), base_quat_wxyz (T, 4), joint_pos (T, 29)) of /robot/state."""
        states = self.topic("/robot/state")
        if not states:
            raise RecordingError(f"{self.path} holds no /robot/state messages")
        return (np.array([p["time_s"] for _, p in states]), np.array([p["base_pos_m"] for _, p in states]),
                np.array([p["base_quat_wxyz"] for _, p in states]), np.array([p["joint_pos_rad"] for _, p in states]))


    def scene(self):
        """The recorded world (engine.scene.Scene), or None for a recording without a
        /scene/description (made before there was one)."""
        from engine.scene_file import scene_from_dict

        described = self.topic("/scene/description")
        return scene_from_dict(described[0][1], f"{self.path} /scene/description") if described else None

    def object_poses(self) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
        """(times (T,), names, poses (T, n, 7) position m + quat wxyz) of /scene; T = 0 without it."""
        frames = self.topic("/scene")
        names = tuple(frames[0][1]["objects"]) if frames else ()
        try:
            poses = np.array([[p["objects"][n] for n in names] for _, p in frames], np.float64).reshape(
                len(frames), len(names), 7)
        except (KeyError, ValueError) as error:
            raise RecordingError(f"{self.path}: a /scene message does not hold the objects of the first one "
                                 f"({', '.join(names)}): {error}") from None
        return np.array([p["time_s"] for _, p in frames], np.float64), names, poses


def read_recording(path: str | Path) -> Recording:
    """Every message of a recording, in order; a killed run's file is read up to its last flush,
    a truncated file up to its last whole message."""
    from mcap.records import Channel, Footer, Message
    from mcap.stream_reader import StreamReader

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"no recording at {path}")
    recording = Recording(path)
    topics: dict[int, str] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    payload = json.loads(record.data)
                    recording.messages.setdefault(topics.get(record.channel_id, "?"), []).append(
                        (record.log_time / 1e9, payload))
                elif isinstance(record, Footer) and record.summary_start == 0:  # the open tail: never closed
                    recording.complete = False
                    recording.problem = (f"the recording was not closed (a killed run): read up to its last "
                                         f"flush, {recording.duration_s:.2f} s")
        except Exception as error:  # a killed run: the file ends inside a record
            if not recording.messages:
                raise RecordingError(f"{path} is not a readable MCAP recording: {type(error).__name__}: {error}") \
                    from error
            recording.complete = False
            recording.problem = f"the file ends mid-record after {recording.duration_s:.2f} s ({type(error).__name__})"
    sessions = recording.topic("/session")
    if not sessions or sessions[0][1].get("format") != RECORDING_FORMAT:
        raise RecordingError(f"{path} is an MCAP file but not an EgoPriMo session ({RECORDING_FORMAT})")
    return recording
