"""The live session over Eclipse Zenoh: prompts, commands and an egocentric stream in;
motion, robot state, status and errors out; an info queryable.

    bridge = ZenohBridge(session, robot="g1")           # session: an app.live_session.LiveSession
    bridge.start()                                      # peer on tcp/127.0.0.1:7447, no multicast scouting
    ...                                                 # another process: put egoprimo/g1/prompt "wave your right hand"
    bridge.close()

Keys (DESIGN.md; payloads in the README):
  in   egoprimo/<robot>/prompt       UTF-8 text, or JSON {"text": ..., "id": ...}
       egoprimo/<robot>/cmd          JSON {"cmd": "/stop", "id": ...} (the REPL's slash commands) or the text "/stop"
       egoprimo/<robot>/ego/frame    a JPEG (or PNG) image, raw bytes (`egoprimo run --source zenoh`)
       egoprimo/<robot>/ego/pose     JSON {"position_m": [x, y, z], "quat_wxyz": [w, x, y, z]}: that camera, now
  out  egoprimo/<robot>/motion       JSON, each new plan: its SMPL frames (joints, pose, translation) on the clock
       egoprimo/<robot>/robot/state  JSON, `state_hz` times a second: the G1's pelvis pose and joint angles
       egoprimo/<robot>/status       JSON, every `status_every_s` and after each input
       egoprimo/<robot>/error        JSON {"error": ..., "key": ..., "id": ...}
  get  egoprimo/<robot>/info         JSON: version, checkpoint, mode, source, keys, joint names
Every malformed payload is answered on the error key (with its "id" when it has one) and
changes nothing else; no payload prints a traceback.

Threads. Zenoh's callbacks only copy the payload (refused unread when it is over the
key's byte limit) into a bounded queue per key (`INBOX_LIMITS`: items and bytes), which
drops its oldest payloads when full (each answered on the error key, counted in the
status as `dropped`); each queue's own thread (`zenoh-in-<key>`) parses and acts. So a
slow payload (an image to decode) delays only its own key: prompts and commands never wait
behind frames, and /stop and /reset (found by a byte search, before any parsing) have a
queue of their own that no other command can fill. Images are checked from their header
(PNG, JPEG) before any decoding: at most MAX_FRAME_SIDE_PX a side, and only when the
session takes frames from Zenoh. Lines from Zenoh are the session's `origin="zenoh"`
(app.live_session: no file paths, at most 16 sampler steps, no /quit). Outgoing plans, states and statuses are sent by the bridge's
`zenoh-out` thread, never by the control loop or the planner.
"""

from __future__ import annotations

import json
import logging
import math
import struct
import threading
import time
from collections import deque

from engine.errors import EgoPriMoError

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
MAX_PAYLOAD_BYTES = 64 * 1024  # a prompt is at most 300 characters; anything this big is refused unread
MAX_FRAME_BYTES = 4 * 2**20  # an egocentric JPEG
MAX_FRAME_SIDE_PX = 4096  # an image wider or taller (by its header) is refused before decoding
MAX_POSITION_M = 100.0  # an ego/pose farther than this from the origin (any axis) is refused
MAX_ID_CHARS = 200  # an "id" to echo: a string this long at most, or a number
INPUT_KEYS = ("prompt", "cmd", "ego/frame", "ego/pose")
# payloads queued per key (at most this many, and this many bytes), then the oldest go; "cmd/urgent" is the
# lane of the commands nothing may delay (/stop, /reset), apart from the other commands
INBOX_LIMITS = {"prompt": (1024, 8 * 2**20), "cmd": (1024, 8 * 2**20), "cmd/urgent": (64, 2**20),
                "ego/frame": (4, 4 * MAX_FRAME_BYTES), "ego/pose": (1024, 8 * 2**20)}
URGENT_COMMANDS = (b"/stop", b"/reset")


class ZenohBridgeError(EgoPriMoError, RuntimeError):
    """The bridge could not open its Zenoh session (the message says why)."""


class PayloadError(EgoPriMoError, ValueError):
    """A payload that is not a prompt or command (the message goes out on the error key,
    with `request_id`, the payload's "id", when it had one)."""

    def __init__(self, message: str, request_id=None):
        super().__init__(message)
        self.request_id = request_id


def default_config(listen: str = DEFAULT_LISTEN):
    """Peer mode, listening on loopback only, multicast scouting off."""
    return _peer_config("listen/endpoints", listen)


def client_config(connect: str):
    """Peer mode, connecting to one endpoint (a bridge's listen address), multicast scouting off."""
    return _peer_config("connect/endpoints", connect)


def _peer_config(endpoints_key: str, endpoint: str):
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5(endpoints_key, json.dumps([endpoint]))
    return config


def load_config(path):
    """A Zenoh configuration file (JSON5, e.g. docs/zenoh_deployment.json5); ZenohBridgeError
    naming the file and the reason when it is missing or does not parse."""
    import zenoh
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise ZenohBridgeError(f"--zenoh-config {path}: no such file")
    try:
        return zenoh.Config.from_file(str(path))
    except Exception as error:  # zenoh's own ZError: the file's syntax or an unknown key
        raise ZenohBridgeError(f"--zenoh-config {path} is not a Zenoh configuration: {error}") from None


def config_endpoints(config) -> str:
    """Where a Zenoh configuration listens and connects, as one line (e.g. 'listen tcp/127.0.0.1:7447')."""
    try:
        mode = json.loads(config.get_json("mode")) or "peer"
    except Exception:  # not set: zenoh's default
        mode = "peer"
    parts = []
    for what in ("listen", "connect"):
        try:
            endpoints = json.loads(config.get_json(f"{what}/endpoints"))
        except Exception:  # not set
            continue
        if isinstance(endpoints, dict):  # zenoh's defaults are per mode
            endpoints = endpoints.get(mode) or []
        if endpoints:
            parts.append(f"{what} {', '.join(map(str, endpoints))}")
    return "; ".join(parts) or "zenoh's default endpoints"


def parse_prompt(data: bytes) -> tuple[str, object]:
    """A prompt payload -> (text, id or None): UTF-8 text, or JSON {"text": str, "id": any}."""
    return _text_or_field(data, "text", '{"text": "wave your right hand", "id": ...}')


def parse_command(data: bytes) -> tuple[str, object]:
    """A command payload -> (the slash command line, id or None)."""
    text, request_id = _text_or_field(data, "cmd", '{"cmd": "/stop", "id": ...}')
    text = text.strip()
    if not text.startswith("/"):
        raise PayloadError(f"a command starts with / (e.g. /stop), got {text[:40]!r}; prompts go to the prompt key")
    return text, request_id


def parse_frame(data: bytes):
    """An ego/frame payload (JPEG or PNG bytes) -> (H, W, 3) uint8 RGB; its size is read
    from its header first, and an image over MAX_FRAME_SIDE_PX a side is refused undecoded."""
    import cv2
    import numpy as np

    if len(data) > MAX_FRAME_BYTES:
        raise PayloadError(f"frame of {len(data)} bytes refused; the limit is {MAX_FRAME_BYTES}")
    width, height = image_size(data)
    if max(width, height) > MAX_FRAME_SIDE_PX or min(width, height) < 1:
        raise PayloadError(f"ego/frame of {width} x {height} px refused undecoded; the limit is "
                           f"{MAX_FRAME_SIDE_PX} x {MAX_FRAME_SIDE_PX}")
    _quiet_opencv()
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None or image.shape[:2] != (height, width):
        raise PayloadError(f"ego/frame takes a JPEG or PNG image as raw bytes; {len(data)} bytes did not decode")
    return np.ascontiguousarray(image[..., ::-1])


def _quiet_opencv() -> None:
    """OpenCV's decoders print a warning line to stderr per corrupt image; a payload must not
    write to the user's terminal (the error key says what was wrong), so only its errors print."""
    import cv2.utils.logging as cv_logging

    if cv_logging.getLogLevel() > cv_logging.LOG_LEVEL_ERROR:
        cv_logging.setLogLevel(cv_logging.LOG_LEVEL_ERROR)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}  # start-of-frame markers


def image_size(data: bytes) -> tuple[int, int]:
    """(width, height) px of a PNG (its IHDR) or a JPEG (its start-of-frame segment), read
    from the header without decoding; PayloadError for anything else."""
    if data[:8] == _PNG_SIGNATURE:
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise PayloadError("ego/frame: a PNG without its IHDR header")
        return struct.unpack(">II", data[16:24])
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 4 <= len(data):
            if data[i] != 0xFF:
                raise PayloadError(f"ego/frame: a JPEG whose segment at byte {i} does not start with 0xFF")
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:  # segments without a length
                i += 2
                continue
            if marker in (0xD9, 0xDA):  # end of image, start of scan: no frame header before them
                break
            (length,) = struct.unpack(">H", data[i + 2:i + 4])
            if marker in _JPEG_SOF:
                if i + 9 > len(data):
                    break
                height, width = struct.unpack(">HH", data[i + 5:i + 9])
                return width, height
            i += 2 + length
        raise PayloadError("ego/frame: a JPEG without a frame header (SOF) before its image data")
    raise PayloadError(f"ego/frame takes a JPEG or PNG image as raw bytes; {len(data)} bytes are neither")


def parse_pose(data: bytes):
    """An ego/pose payload -> (7,) position m + unit quaternion wxyz."""
    return parse_pose_message(data)[0]


def parse_pose_message(data: bytes):
    """An ego/pose payload -> ((7,) position m + unit quaternion wxyz, its "id" or None)."""
    import numpy as np

    example = '{"position_m": [0, 0, 1.6], "quat_wxyz": [1, 0, 0, 0]}'
    message = _json_object(_decode(data))
    request_id = _request_id(message)
    try:
        position = np.array(message["position_m"], np.float64).reshape(3)
        quat = np.array(message["quat_wxyz"], np.float64).reshape(4)
    except (KeyError, TypeError, ValueError, OverflowError):
        raise PayloadError(f"ego/pose is {example} (world frame, z up, m)", request_id) from None
    if not (np.isfinite(position).all() and np.isfinite(quat).all()):
        raise PayloadError("ego/pose needs finite numbers", request_id)
    if np.abs(position).max() > MAX_POSITION_M:
        raise PayloadError(f"ego/pose position [{', '.join(f'{v:.4g}' for v in position)}] m is beyond "
                           f"{MAX_POSITION_M:g} m of the origin", request_id)
    with np.errstate(over="ignore"):  # a norm of 1e308s is inf, refused below
        norm = float(np.linalg.norm(quat))
    if not 1e-6 < norm < 1e6:
        raise PayloadError(f"ego/pose needs a quaternion of norm 1 (it is normalised), got norm {norm:.3g}",
                           request_id)
    return np.concatenate([position, quat / norm]), request_id


def _text_or_field(data: bytes, field: str, example: str) -> tuple[str, object]:
    """Plain UTF-8 text, or a JSON object whose `field` is the text (and "id" an id to echo)."""
    text = _decode(data)
    if not text.lstrip().startswith("{"):
        return text, None
    message = _json_object(text)
    request_id = _request_id(message)
    if not isinstance(message.get(field), str):
        raise PayloadError(f'a JSON payload here is {example}; "{field}" is missing or not a string', request_id)
    return message[field], request_id


def _request_id(message: dict):
    """The payload's "id" to echo: a string of at most MAX_ID_CHARS, a finite number, or None."""
    request_id = message.get("id")
    if request_id is None or isinstance(request_id, bool):
        return request_id
    if isinstance(request_id, str) and len(request_id) <= MAX_ID_CHARS:
        return request_id
    if isinstance(request_id, int) and abs(request_id) < 2**63 or isinstance(request_id, float) and math.isfinite(
            request_id):
        return request_id
    raise PayloadError(f'"id" is a string of at most {MAX_ID_CHARS} characters or a finite number, got '
                       f'{type(request_id).__name__}')


def _decode(data: bytes) -> str:
    if len(data) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"payload of {len(data)} bytes refused; the limit is {MAX_PAYLOAD_BYTES}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise PayloadError(f"payload is not UTF-8 text ({error.reason} at byte {error.start})") from None


def _json_object(text: str) -> dict:
    try:
        message = json.loads(text)
    except json.JSONDecodeError as error:
        raise PayloadError(f"payload is not valid JSON: {error.msg} at character {error.pos}") from None
    except RecursionError:
        raise PayloadError("payload JSON is nested too deep (a prompt, command or pose is one flat object)") from None
    if not isinstance(message, dict):
        raise PayloadError("a JSON payload must be an object")
    return message


class _Inbox:
    """One input lane's bounded queue of raw payloads (at most `max_items` and `max_bytes`)
    and the thread that handles them in order. When full, the oldest payloads are dropped
    (`on_drop` answers each)."""

    def __init__(self, key: str, max_items: int, max_bytes: int, handle, on_drop):
        self.key = key
        self.dropped = 0
        self._items: deque = deque()
        self._bytes = 0
        self._max_items, self._max_bytes = int(max_items), int(max_bytes)
        self._handle, self._on_drop = handle, on_drop
        self._ready = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"zenoh-in-{key.replace('/', '-')}", daemon=True)
        self._thread.start()

    def put(self, data: bytes) -> None:
        dropped = 0
        with self._ready:
            while self._items and (len(self._items) >= self._max_items or self._bytes + len(data) > self._max_bytes):
                self._bytes -= len(self._items.popleft())
                dropped += 1
            self.dropped += dropped
            self._items.append(data)
            self._bytes += len(data)
            self._ready.notify()
        for _ in range(dropped):
            self._on_drop(self.key)

    def close(self) -> None:
        with self._ready:
            self._closed = True
            self._ready.notify()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while True:
            with self._ready:
                while not self._items and not self._closed:
                    self._ready.wait()
                if self._closed:
                    return
                data = self._items.popleft()
                self._bytes -= len(data)
            self._handle(self.key.removesuffix("/urgent"), data)


class ZenohBridge:
    """A LiveSession's prompts and commands over Zenoh (see the module doc)."""

    def __init__(self, session, robot: str = "g1", config=None, status_every_s: float = 1.0,
                 state_hz: float = 30.0, checkpoint: str = ""):
        self.session = session
        self.robot = robot
        self.prefix = f"egoprimo/{robot}"
        self.config = config if config is not None else default_config()
        self.status_every_s = float(status_every_s)
        self.state_hz = float(state_hz)
        self.checkpoint = str(checkpoint)
        self.errors_sent = 0
        self._zenoh = None
        self._publishers: dict = {}
        self._subscribers: list = []
        self._queryable = None
        self._inboxes: dict[str, _Inbox] = {}
        self._lock = threading.Lock()
        self._plans: deque = deque(maxlen=8)  # plans waiting for the out thread
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def endpoints(self) -> str:
        """Where this bridge listens / connects (from its configuration)."""
        return config_endpoints(self.config)

    def start(self) -> None:
        import zenoh

        try:
            self._zenoh = zenoh.open(self.config)
        except Exception as error:  # zenoh raises its own ZError
            raise ZenohBridgeError(f"could not open the Zenoh session ({self.endpoints}): {error} (is another "
                                   "egoprimo listening there? pass --zenoh-config)") from None
        for name in ("status", "error", "motion", "robot/state"):
            # an error or a plan is never dropped under load; a state or a status is superseded by the next
            control = zenoh.CongestionControl.BLOCK if name in ("error", "motion") else zenoh.CongestionControl.DROP
            self._publishers[name] = self._zenoh.declare_publisher(f"{self.prefix}/{name}", congestion_control=control)
        self._inboxes = {lane: _Inbox(lane, *limits, self._on, self._dropped) for lane, limits in INBOX_LIMITS.items()}
        self._subscribers = [
            self._zenoh.declare_subscriber(f"{self.prefix}/{key}", lambda sample, key=key: self._receive(key, sample))
            for key in INPUT_KEYS
        ]
        self._queryable = self._zenoh.declare_queryable(f"{self.prefix}/info", self._on_info)
        self.session.engine.plan_listeners.append(self._plans.append)
        self.session.error_listeners.append(self._session_error)
        self._thread = threading.Thread(target=self._out_loop, name="zenoh-out", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._plans.append in self.session.engine.plan_listeners:
            self.session.engine.plan_listeners.remove(self._plans.append)
        if self._session_error in self.session.error_listeners:
            self.session.error_listeners.remove(self._session_error)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._zenoh is not None:
            for subscriber in self._subscribers:
                subscriber.undeclare()
            if self._queryable is not None:
                self._queryable.undeclare()
            for inbox in self._inboxes.values():
                inbox.close()
            self._zenoh.close()
            self._zenoh = None

    @property
    def dropped(self) -> dict[str, int]:
        """Payloads dropped unread per input lane (their queue was full)."""
        return {lane: inbox.dropped for lane, inbox in self._inboxes.items()}

    # -- in
    def _receive(self, key: str, sample) -> None:
        """Zenoh's callback: refuse what is over the key's size unread, queue the rest (never blocks)."""
        try:
            limit = MAX_FRAME_BYTES if key == "ego/frame" else MAX_PAYLOAD_BYTES
            size = len(sample.payload)
            if size > limit:
                self._error(f"payload of {size} bytes refused unread; the limit is {limit} on this key", key, None)
                return
            data = sample.payload.to_bytes()
            urgent = key == "cmd" and any(verb in data for verb in URGENT_COMMANDS)  # a byte search, no parsing
            self._inboxes["cmd/urgent" if urgent else key].put(data)
        except Exception as error:  # the callback must outlive any sample
            log.warning("zenoh bridge: %s payload not queued: %s", key, error)

    def _dropped(self, lane: str) -> None:
        key = lane.removesuffix("/urgent")
        self.session.dropped_inputs[key] = self.session.dropped_inputs.get(key, 0) + 1
        self._error("the oldest queued payload was dropped unread: this key's queue was full; send less often",
                    key, None)

    def _on(self, key: str, data: bytes) -> None:
        """One payload, on its key's own thread: parsed, then given to the session."""
        request_id = None
        try:
            if key == "ego/frame":
                self.session.check_pushed_source("frames")  # refused before any decoding
                self.session.push_ego_frame(parse_frame(data))
                return
            if key == "ego/pose":  # parsed first (cheap): a refusal echoes its id
                pose, request_id = parse_pose_message(data)
                self.session.push_ego_pose(pose)
                return
            if key == "prompt":
                text, request_id = parse_prompt(data)
            else:
                text, request_id = parse_command(data)
            answer = self.session.handle(text, origin="zenoh")
            self.session.say(f"zenoh > {text[:120]}: {answer.text.splitlines()[0] if answer.text else ''}")
            if not answer.ok:
                self._error(answer.text, key, request_id)
            self._publish_status(request_id, answer.text if answer.ok else None)
        except PayloadError as error:
            self._error(str(error), key, error.request_id)
        except EgoPriMoError as error:  # a frame or pose this session does not take
            self._error(str(error), key, request_id)
        except Exception as error:  # the bridge must outlive any payload: one line, no traceback
            log.warning("zenoh bridge: a %s payload failed: %s: %s", key, type(error).__name__, error)
            self._error(f"{type(error).__name__}: {error}", key, request_id)

    def _session_error(self, message: str) -> None:
        """A session error (app.live_session.report_error, e.g. the robot holding its pose)."""
        self._error(message, "robot/state", None)

    # -- out
    def _error(self, message: str, key: str, request_id) -> None:
        payload = {"error": message, "key": f"{self.prefix}/{key}"}
        if request_id is not None:
            payload["id"] = request_id
        self.errors_sent += 1
        self._put("error", payload)

    def _publish_status(self, request_id=None, answer: str | None = None) -> None:
        s = self.session.engine.status()
        payload = {"time_s": round(self.session.clock_s, 3), "mode": s.mode, "prompt": s.prompt,
                   "holding": s.holding, "plans": s.replans, "replan_ms": _ms(s.last_replan_s),
                   "prompt_to_motion_ms": _ms(s.prompt_to_motion_s),
                   "real_time_factor": _finite(self.session.real_time_factor()),
                   "falls": self.session.tracker.falls, "errors": s.errors,
                   "held": self.session.tracker.held_reason or None,
                   "stepping": self.session.tracker.stepping, "walks": self.session.tracker.walks,
                   "kicking": self.session.tracker.kicking, "kicks": self.session.tracker.kicks,
                   "reference_lag_m": round(self.session.tracker.reference_lag_m, 3),
                   "stand_in": self.session.tracker.stand_in or None,
                   "blocked_by": self.session.tracker.blocked_by or None,
                   "dropped": {key: n for key, n in self.dropped.items() if n}}
        if request_id is not None:
            payload["id"] = request_id
        if answer is not None:
            payload["answer"] = answer
        self._put("status", payload)

    def _put(self, name: str, payload: dict) -> None:
        with self._lock:
            publisher = self._publishers.get(name)
            if publisher is not None:
                publisher.put(json.dumps(payload))

    def _publish_plan(self, plan) -> None:
        self._put("motion", {
            "index": plan.index, "prompt": plan.prompt, "task": plan.task, "start_s": round(plan.start_s, 4),
            "fps": plan.fps, "n_frames": plan.n_frames, "latency_ms": round(1e3 * plan.latency_s, 1),
            "joints_m": _rounded(plan.joints), "pose_aa_rad": _rounded(plan.pose_aa), "trans_m": _rounded(plan.trans)})

    def _publish_state(self, frame) -> None:
        self._put("robot/state", {
            "time_s": round(frame.time_s, 4), "base_pos_m": _rounded(frame.base_pos_m),
            "base_quat_wxyz": _rounded(frame.base_quat_wxyz), "joint_pos_rad": _rounded(frame.joint_pos_rad),
            "fallen": frame.fallen, "falls": frame.falls})

    def _out_loop(self) -> None:
        """Plans as they come, the robot's state at state_hz, the status every status_every_s."""
        next_status = time.monotonic() + self.status_every_s
        last_frame = None
        while not self._stop.wait(1.0 / self.state_hz):
            try:
                while self._plans:
                    self._publish_plan(self._plans.popleft())
                frame = self.session.latest_frame
                if frame is not None and frame is not last_frame:
                    last_frame = frame
                    self._publish_state(frame)
                if time.monotonic() >= next_status:
                    next_status += self.status_every_s
                    self._publish_status()
            except Exception as error:
                log.warning("zenoh bridge: not sent: %s", error)

    def info(self) -> dict:
        """What the info queryable answers."""
        from robot.g1 import JOINT_NAMES

        keys = {"in": [f"{self.prefix}/{k}" for k in ("prompt", "cmd", "ego/frame", "ego/pose")],
                "out": [f"{self.prefix}/{k}" for k in ("motion", "robot/state", "status", "error")],
                "get": [f"{self.prefix}/info"]}
        s = self.session.engine.status()
        return {"product": "egoprimo", "version": _version(), "robot": self.robot, "checkpoint": self.checkpoint,
                "mode": s.mode, "prompt": s.prompt, "source": self.session.source, "keys": keys,
                "joint_names": list(JOINT_NAMES), "smpl_joints": 24, "motion_fps": 30.0}

    def _on_info(self, query) -> None:
        try:
            query.reply(query.key_expr, json.dumps(self.info()))
        except Exception as error:
            log.warning("zenoh bridge: info not answered: %s", error)


def _rounded(array, digits: int = 4) -> list:
    import numpy as np

    return np.round(np.asarray(array, np.float64), digits).tolist()


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("egoprimo")
    except PackageNotFoundError:
        return "unknown"


def _finite(value: float):
    return round(float(value), 3) if value == value and abs(value) != float("inf") else None


def _ms(seconds: float):
    value = _finite(seconds)
    return None if value is None else round(1e3 * seconds, 1)
