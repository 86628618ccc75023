"""`egoprimo run`: the live session, from the REPL or from a script.

A script is a text file of lines `T TEXT` (or `[T] TEXT`): TEXT is a prompt or a slash
command, T the session clock (simulated seconds) to send it at; a line without T comes
`SCRIPT_GAP_S` after the previous one; a line starting with `#` is a comment. Without
--duration a scripted run ends 8 s after its last line.
"""

from __future__ import annotations

import re
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.errors import EgoPriMoError

SCRIPT_GAP_S = 4.0
SCRIPT_TAIL_S = 8.0
STATUS_EVERY_S = 1.0
_LINE = re.compile(r"^\s*(?:\[?(\d+(?:\.\d*)?)\s*s?\]?\s+)?(.*?)\s*$")  # "12.5 wave", "[12.5] wave", "12.5s wave"


class ScriptError(EgoPriMoError, ValueError):
    """A script line that cannot be read (the message names the file and line)."""


@dataclass(frozen=True)
class ScriptLine:
    time_s: float
    text: str
    line_number: int


def parse_script(path: Path) -> list[ScriptLine]:
    try:
        raw = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ScriptError(f"cannot read the script {path}: {error}") from error
    lines, t = [], 0.0
    for number, text in enumerate(raw.splitlines(), 1):
        text = text.strip()
        if not text or text.startswith("#"):
            continue
        match = _LINE.match(text)
        stamp, body = match.group(1), match.group(2)
        if stamp is not None:
            when = float(stamp)
            if lines and when < lines[-1].time_s:
                raise ScriptError(f"{path}:{number}: time {when:g} s comes before the previous line's "
                                  f"{lines[-1].time_s:g} s; lines must be in time order")
            t = when
        elif lines:
            t = lines[-1].time_s + SCRIPT_GAP_S
        if not body:
            raise ScriptError(f"{path}:{number}: a time with nothing to send")
        lines.append(ScriptLine(t, body, number))
    if not lines:
        raise ScriptError(f"{path} holds no prompts or commands")
    return lines


def run_command(headless: bool, source: str, mode: str, script: Path | None, duration: float | None,
                record: Path | None, checkpoint: Path | None, steps: int | None = None, robot: str = "g1",
                zenoh_config: Path | None = None, port: int = 8080, scene: str = "default") -> int:
    from app.live_session import LiveSession, SessionConfig, limit_malloc_arenas
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.model_process import ModelProcess

    from app.sources import parse_source

    if parse_source(source).kind == "sim" and mode == "mimic":  # a bad --source fails before the model loads
        from app.live_session import MIMIC_NEEDS_A_WEARER

        raise EgoPriMoError(MIMIC_NEEDS_A_WEARER)
    if duration is not None and not duration > 0:
        raise EgoPriMoError(f"--duration must be > 0 simulated seconds, got {duration}")
    lines = parse_script(script) if script is not None else None
    from app.zenoh_bridge import default_config, load_config

    # a missing or malformed --zenoh-config fails before the model loads (ZenohBridgeError names the file)
    zenoh_settings = default_config() if zenoh_config is None else load_config(zenoh_config)
    from robot.world import describe_scene, resolve_scene

    # so does a bad --scene (SceneFileError names the file and the field, SceneSpecError the spec)
    world = resolve_scene(scene)
    print(f"scene: {scene}, {describe_scene(world)}", flush=True)
    ckpt_dir = checkpoint or shipped_checkpoint_dir()
    print(f"loading {ckpt_dir} in the model's process ...", flush=True)
    limit_malloc_arenas()  # before the model's process starts: it inherits the setting
    model = ModelProcess(ckpt_dir)
    if model.precision_choice is not None:
        print(f"the model runs {model.precision_choice.describe()}", flush=True)
    session = LiveSession(model, SessionConfig(scene=world), mode=mode, source=source,
                          say=lambda text: print(f"[{session.clock_s:6.2f} s] {text}", flush=True))
    if steps is not None:
        session.engine.set_steps(steps)
    interrupted = False
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _interrupt)
    bridge = view = None
    try:
        session.start()
        bridge = _start_zenoh(session, robot, zenoh_settings, zenoh_config, ckpt_dir)
        if bridge is None and session.source_spec.kind == "zenoh":
            raise EgoPriMoError("--source zenoh takes its frames from the Zenoh bridge, which could not open (above)")
        view = None if headless else _start_view(session, port)
        if record is not None:
            session.start_recording(record)
            print(f"recording to {record}", flush=True)
        if lines is not None:
            end_s = duration if duration is not None else lines[-1].time_s + SCRIPT_TAIL_S
            _run_script(session, lines, end_s)
        elif sys.stdin.isatty():
            from app.repl import run_repl

            print("type a prompt (e.g. 'wave your right hand') or /help; Ctrl-D or /quit ends", flush=True)
            if duration is not None:
                _stop_after(session, duration)
            run_repl(session)
        else:
            _run_stdin(session, duration)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if view is not None:
            view.close()
        if bridge is not None:
            bridge.close()
        signal.signal(signal.SIGTERM, previous)
        recorded = session.recorder.path if session.recorder is not None else None
        summary = _summary(session)
        session.close()
        print(("interrupted; " if interrupted else "") + summary, flush=True)
        if recorded is not None:
            print(f"recording written: {recorded}", flush=True)
    return 130 if interrupted else 0


def _start_zenoh(session, robot: str, config, config_path: Path | None, checkpoint: Path):
    """The Zenoh bridge (app.zenoh_bridge) with `config`. Where the default loopback bridge
    cannot open (another egoprimo holds its port), the session runs on without it and says
    why; a --zenoh-config deployment that cannot open ends the run (ZenohBridgeError)."""
    from app.zenoh_bridge import ZenohBridge, ZenohBridgeError

    bridge = ZenohBridge(session, robot=robot, config=config, checkpoint=str(checkpoint))
    try:
        bridge.start()
    except ZenohBridgeError as error:
        if config_path is not None:
            raise
        print(f"egoprimo: Zenoh is off for this session: {error}", file=sys.stderr, flush=True)
        return None
    where = f"--zenoh-config {config_path}: {bridge.endpoints}" if config_path is not None else bridge.endpoints
    print(f"zenoh: prompts on egoprimo/{robot}/prompt, commands on egoprimo/{robot}/cmd ({where})", flush=True)
    return bridge


def _start_view(session, port: int):
    """The browser view (app.view) on loopback; a session that cannot serve it runs on without it."""
    from app.view import BrowserView

    view = BrowserView(session, port=port)
    try:
        view.start()
    except Exception as error:  # ViewError (the port is taken), or viser's own
        print(f"egoprimo: no browser view this session: {error}", file=sys.stderr, flush=True)
        return None
    print(f"view: {view.url} (open it in a browser: the robot, the SMPL body, the head camera, a prompt box)",
          flush=True)
    return view


def _interrupt(signum, frame) -> None:
    """SIGTERM ends a run as Ctrl-C does: the recording is closed, the summary printed."""
    raise KeyboardInterrupt


def _run_script(session, lines: list[ScriptLine], end_s: float) -> None:
    next_status = STATUS_EVERY_S
    pending = list(lines)
    while session.running and session.clock_s < end_s:
        while pending and pending[0].time_s <= session.clock_s:
            item = pending.pop(0)
            answer = session.handle(item.text)
            print(f"[{session.clock_s:6.2f} s] > {item.text}\n           {answer.text}", flush=True)
            if answer.quit:
                return
        if session.clock_s >= next_status:
            print(f"[{session.clock_s:6.2f} s] {session.status_line()} | {_body_line(session)}", flush=True)
            next_status += STATUS_EVERY_S
        time.sleep(0.01)


def _run_stdin(session, duration: float | None) -> None:
    """Lines from a pipe, as if typed; ends at end of input, or with --duration when that
    is over (an empty or closed stdin then just runs the session), printing the status."""
    import threading

    if duration is not None:
        _stop_after(session, duration)
    done = threading.Event()
    next_status = STATUS_EVERY_S

    def read():
        for line in sys.stdin:
            if not line.strip():
                continue
            answer = session.handle(line)
            print(f"[{session.clock_s:6.2f} s] > {line.strip()}\n           {answer.text}", flush=True)
            if answer.quit:
                break
        done.set()

    threading.Thread(target=read, daemon=True).start()
    while session.running and (duration is not None or not done.is_set()):
        if session.clock_s >= next_status:
            print(f"[{session.clock_s:6.2f} s] {session.status_line()} | {_body_line(session)}", flush=True)
            next_status += STATUS_EVERY_S
        time.sleep(0.05)


def _stop_after(session, duration_s: float) -> None:
    import threading

    def watch():
        session.wait_until(duration_s)
        session.request_stop()

    threading.Thread(target=watch, daemon=True).start()


def _body_line(session) -> str:
    """Where the SMPL body's wrists and pelvis are (m) and how far it leans, so a log shows the motion."""
    joints = session.engine.joints_at(session.clock_s)
    spine = joints[12] - joints[0]  # pelvis -> neck
    lean_deg = float(np.degrees(np.arccos(np.clip(spine[2] / np.linalg.norm(spine), -1.0, 1.0))))
    return (f"body: pelvis z {joints[0, 2]:.2f}, wrists z L {joints[20, 2]:.2f} / R {joints[21, 2]:.2f} m, "
            f"torso lean {lean_deg:.0f} deg, pelvis xy ({joints[0, 0]:.2f}, {joints[0, 1]:.2f})")


def _summary(session) -> str:
    s = session.engine.status()
    answered = f"{1e3 * s.prompt_to_motion_s:.0f} ms" if s.prompt_to_motion_s == s.prompt_to_motion_s else "n/a"
    return (f"ran {session.clock_s:.1f} simulated s: {s.replans} plans, re-plan median {1e3 * s.median_replan_s:.0f} ms, "
            f"prompt-to-motion {answered} (last prompt), falls {session.tracker.falls}, engine errors {s.errors}")

