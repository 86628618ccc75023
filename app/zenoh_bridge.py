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
Every malformed payload is answered on the error key and changes nothing else. Outgoing
messages are sent by the bridge's own thread (`zenoh-out`), never by the control loop or
the planner.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque

from engine.errors import EgoPriMoError

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
MAX_PAYLOAD_BYTES = 64 * 1024  # a prompt is at most 300 characters; anything this big is refused unread
MAX_FRAME_BYTES = 4 * 2**20  # an egocentric JPEG


class ZenohBridgeError(EgoPriMoError, RuntimeError):
    """The bridge could not open its Zenoh session (the message says why)."""


class PayloadError(EgoPriMoError, ValueError):
    """A payload that is not a prompt or command (the message goes out on the error key)."""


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
    """An ego/frame payload (JPEG or PNG bytes) -> (H, W, 3) uint8 RGB."""
    import cv2
    import numpy as np

    if len(data) > MAX_FRAME_BYTES:
        raise PayloadError(f"frame of {len(data)} bytes refused; the limit is {MAX_FRAME_BYTES}")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    if image is None:
        raise PayloadError(f"ego/frame takes a JPEG or PNG image as raw bytes; {len(data)} bytes did not decode")
    return np.ascontiguousarray(image[..., ::-1])


def parse_pose(data: bytes):
    """An ego/pose payload -> (7,) position m + unit quaternion wxyz."""
    import numpy as np

    example = '{"position_m": [0, 0, 1.6], "quat_wxyz": [1, 0, 0, 0]}'
    message = _json_object(_decode(data))
    try:
        position = np.array(message["position_m"], np.float64).reshape(3)
        quat = np.array(message["quat_wxyz"], np.float64).reshape(4)
    except (KeyError, TypeError, ValueError):
        raise PayloadError(f"ego/pose is {example} (world frame, z up, m)") from None
    norm = float(np.linalg.norm(quat))
    if not (np.isfinite(position).all() and np.isfinite(quat).all()) or norm < 1e-6:
        raise PayloadError("ego/pose needs finite numbers and a non-zero quaternion")
    return np.concatenate([position, quat / norm])


def _text_or_field(data: bytes, field: str, example: str) -> tuple[str, object]:
    """Plain UTF-8 text, or a JSON object whose `field` is the text (and "id" an id to echo)."""
    text = _decode(data)
    if not text.lstrip().startswith("{"):
        return text, None
    message = _json_object(text)
    if not isinstance(message.get(field), str):
        raise PayloadError(f'a JSON payload here is {example}; "{field}" is missing or not a string')
    return message[field], message.get("id")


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
    if not isinstance(message, dict):
        raise PayloadError("a JSON payload must be an object")
    return message


class ZenohBridge:
    """A LiveSession's prompts and commands over Zenoh (see the module doc)."""

    def __init__(self, session, robot: str = "g1", config=None, status_every_s: float = 1.0,
                 state_hz: float = 30.0, checkpoint: str = ""):
        self.session = session
        self.robot = robot
        self.prefix = f"egoprimo/{robot}"
        self.config = config
        self.status_every_s = float(status_every_s)
        self.state_hz = float(state_hz)
        self.checkpoint = str(checkpoint)
        self.errors_sent = 0
        self._zenoh = None
        self._publishers: dict = {}
        self._subscribers: list = []
        self._queryable = None
        self._lock = threading.Lock()
        self._plans: deque = deque(maxlen=8)  # plans waiting for the out thread
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        import zenoh

        try:
            self._zenoh = zenoh.open(self.config if self.config is not None else default_config())
        except Exception as error:  # zenoh raises its own ZError
            raise ZenohBridgeError(f"could not open the Zenoh session: {error} (is another egoprimo listening on "
                                   f"{DEFAULT_LISTEN}? pass --zenoh-config)") from None
        for name in ("status", "error", "motion", "robot/state"):
            # an error or a plan is never dropped under load; a state or a status is superseded by the next
            control = zenoh.CongestionControl.BLOCK if name in ("error", "motion") else zenoh.CongestionControl.DROP
            self._publishers[name] = self._zenoh.declare_publisher(f"{self.prefix}/{name}", congestion_control=control)
        self._subscribers = [
            self._zenoh.declare_subscriber(f"{self.prefix}/{key}", lambda sample, key=key: self._on(key, sample))
            for key in ("prompt", "cmd", "ego/frame", "ego/pose")
        ]
        self._queryable = self._zenoh.declare_queryable(f"{self.prefix}/info", self._on_info)
        self.session.engine.plan_listeners.append(self._plans.append)
        self._thread = threading.Thread(target=self._out_loop, name="zenoh-out", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._plans.append in self.session.engine.plan_listeners:
            self.session.engine.plan_listeners.remove(self._plans.append)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._zenoh is not None:
            for subscriber in self._subscribers:
                subscriber.undeclare()
            if self._queryable is not None:
                self._queryable.undeclare()
            self._zenoh.close()
            self._zenoh = None

    # -- in
    def _on(self, key: str, sample) -> None:
        request_id = None
        try:
            data = sample.payload.to_bytes()
            if key == "ego/frame":
                self.session.push_ego_frame(parse_frame(data))
                return
            if key == "ego/pose":
                self.session.push_ego_pose(parse_pose(data))
                return
            if key == "prompt":
                text, request_id = parse_prompt(data)
            else:
                text, request_id = parse_command(data)
            answer = self.session.handle(text)
            self.session.say(f"zenoh > {text[:120]}: {answer.text.splitlines()[0] if answer.text else ''}")
            if not answer.ok:
                self._error(answer.text, key, request_id)
            elif answer.quit:
                self._error("/quit is the terminal's: a Zenoh client cannot end the session", key, request_id)
            self._publish_status(request_id, answer.text if answer.ok else None)
        except (PayloadError, EgoPriMoError) as error:  # a bad payload, or a frame this session does not take
            self._error(str(error), key, request_id)
        except Exception as error:  # the bridge must outlive any payload
            log.exception("zenoh bridge: %s payload", key)
            self._error(f"{type(error).__name__}: {error}", key, request_id)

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
                   "falls": self.session.tracker.falls, "errors": s.errors}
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
