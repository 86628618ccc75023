"""Prompts and commands over Eclipse Zenoh (issue 9, first part: prompts and commands in,
status and errors out; motion, robot state, the info queryable and an egocentric source
come next).

    bridge = ZenohBridge(session, robot="g1")           # session: an app.live_session.LiveSession
    bridge.start()                                      # peer on tcp/127.0.0.1:7447, no multicast scouting
    ...                                                 # another process: put egoprimo/g1/prompt "wave your right hand"
    bridge.close()

Keys (DESIGN.md): `egoprimo/<robot>/prompt` in (UTF-8 text, or JSON {"text": ..., "id": ...}),
`egoprimo/<robot>/cmd` in (JSON {"cmd": "/stop", "id": ...}: the REPL's slash commands, or the
bare text "/stop"), `egoprimo/<robot>/status` out (JSON, every `status_every_s` and after
each input), `egoprimo/<robot>/error` out (JSON {"error": ..., "key": ..., "id": ...}). Every
malformed payload is answered on the error key and changes nothing else.
"""

from __future__ import annotations

import json
import logging
import threading

from engine.errors import EgoPriMoError

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
MAX_PAYLOAD_BYTES = 64 * 1024  # a prompt is at most 300 characters; anything this big is refused unread


class ZenohBridgeError(EgoPriMoError, RuntimeError):
    """The bridge could not open its Zenoh session (the message says why)."""


class PayloadError(EgoPriMoError, ValueError):
    """A payload that is not a prompt or command (the message goes out on the error key)."""


def default_config(listen: str = DEFAULT_LISTEN):
    """Peer mode, listening on loopback only, multicast scouting off."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([listen]))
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

    def __init__(self, session, robot: str = "g1", config=None, status_every_s: float = 1.0):
        self.session = session
        self.prefix = f"egoprimo/{robot}"
        self.config = config
        self.status_every_s = float(status_every_s)
        self._zenoh = None
        self._publishers: dict = {}
        self._subscribers: list = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        import zenoh

        try:
            self._zenoh = zenoh.open(self.config if self.config is not None else default_config())
        except Exception as error:  # zenoh raises its own ZError
            raise ZenohBridgeError(f"could not open the Zenoh session: {error} (is another egoprimo listening on "
                                   f"{DEFAULT_LISTEN}? pass --zenoh-config)") from None
        for name in ("status", "error"):
            self._publishers[name] = self._zenoh.declare_publisher(f"{self.prefix}/{name}")
        self._subscribers = [
            self._zenoh.declare_subscriber(f"{self.prefix}/prompt", lambda sample: self._on("prompt", sample)),
            self._zenoh.declare_subscriber(f"{self.prefix}/cmd", lambda sample: self._on("cmd", sample)),
        ]
        self._thread = threading.Thread(target=self._status_loop, name="zenoh-status", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._zenoh is not None:
            for subscriber in self._subscribers:
                subscriber.undeclare()
            self._zenoh.close()
            self._zenoh = None

    # -- in
    def _on(self, key: str, sample) -> None:
        request_id = None
        try:
            data = sample.payload.to_bytes()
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
        except PayloadError as error:
            self._error(str(error), key, request_id)
        except Exception as error:  # the bridge must outlive any payload
            log.exception("zenoh bridge: %s payload", key)
            self._error(f"{type(error).__name__}: {error}", key, request_id)

    # -- out
    def _error(self, message: str, key: str, request_id) -> None:
        payload = {"error": message, "key": f"{self.prefix}/{key}"}
        if request_id is not None:
            payload["id"] = request_id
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

    def _status_loop(self) -> None:
        while not self._stop.wait(self.status_every_s):
            try:
                self._publish_status()
            except Exception as error:
                log.warning("zenoh bridge: status not sent: %s", error)


def _finite(value: float):
    return round(float(value), 3) if value == value and abs(value) != float("inf") else None


def _ms(seconds: float):
    value = _finite(seconds)
    return None if value is None else round(1e3 * seconds, 1)
