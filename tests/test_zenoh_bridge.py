"""app/zenoh_bridge.py: payload parsing, and a second process steering a live session over a
real Zenoh session on loopback (prompts in, status and errors out, malformed payloads answered)."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest

from app.zenoh_bridge import PayloadError, parse_command, parse_prompt

os.environ.setdefault("MUJOCO_GL", "egl")


def test_payloads_parse_or_say_what_is_wrong():
    assert parse_prompt(b"wave your right hand") == ("wave your right hand", None)
    assert parse_prompt(b'{"text": "bow", "id": 7}') == ("bow", 7)
    assert parse_command(b"/stop") == ("/stop", None)
    assert parse_command(b'{"cmd": "/steps 8", "id": "a"}') == ("/steps 8", "a")
    for data, message in ((b"\xff\xfe", "not UTF-8"), (b"{nope", "not valid JSON"), (b'{"txt": "bow"}', '"text" is missing'),
                          (b"x" * (65 * 1024), "limit is 65536")):
        with pytest.raises(PayloadError, match=message):
            parse_prompt(data)
    with pytest.raises(PayloadError, match="a command starts with /"):
        parse_command(b"wave")
    with pytest.raises(PayloadError, match="not valid JSON: Expecting ',' delimiter"):
        parse_command(b'{"cmd": "/stop"')
    assert parse_prompt(b"[1, 2]") == ("[1, 2]", None)  # not JSON-shaped as an object: plain text


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


CLIENT = textwrap.dedent('''
    import json, sys, time, zenoh
    port = sys.argv[1]
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    z = zenoh.open(config)
    seen = {"status": [], "error": []}
    subs = [z.declare_subscriber(f"egoprimo/g1/{k}", lambda s, k=k: seen[k].append(json.loads(s.payload.to_bytes())))
            for k in ("status", "error")]
    time.sleep(1.0)
    z.put("egoprimo/g1/prompt", json.dumps({"text": "raise both hands", "id": 42}))
    for payload in (b"\\xff\\xfe", b"{nope", b'{"cmd": 3}', b"x" * (1024 * 1024)):
        z.put("egoprimo/g1/prompt", payload)
    z.put("egoprimo/g1/cmd", json.dumps({"cmd": "/fly", "id": "c1"}))
    deadline = time.time() + 20
    while time.time() < deadline and not any(s.get("id") == 42 for s in seen["status"]):
        time.sleep(0.05)
    time.sleep(1.5)
    print(json.dumps(seen))
    z.close()
''')


@pytest.mark.slow
def test_a_second_process_prompts_the_session_over_zenoh(tmp_path):
    from app.live_session import LiveSession, SessionConfig
    from app.zenoh_bridge import ZenohBridge, default_config
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.model_process import ModelProcess

    port = _free_port()
    session = LiveSession(ModelProcess(shipped_checkpoint_dir()), SessionConfig(), say=lambda text: None)
    session.start()
    bridge = ZenohBridge(session, config=default_config(f"tcp/127.0.0.1:{port}"))
    bridge.start()
    try:
        script = tmp_path / "client.py"
        script.write_text(CLIENT)
        out = subprocess.run([sys.executable, str(script), str(port)], capture_output=True, text=True, timeout=90)
        assert out.returncode == 0, out.stderr
        seen = json.loads(out.stdout.strip().splitlines()[-1])
        answered = [s for s in seen["status"] if s.get("id") == 42]
        assert answered and answered[0]["prompt"] == "raise both hands"
        assert "re-planning now" in answered[0]["answer"]
        errors = seen["error"]
        assert len(errors) == 5, errors
        assert any("not UTF-8" in e["error"] for e in errors)
        assert any("not valid JSON" in e["error"] for e in errors)
        assert any("limit is 65536" in e["error"] for e in errors)
        assert any(e.get("id") == "c1" and "unknown command '/fly'" in e["error"] for e in errors)
        assert session.engine.status().prompt == "raise both hands"  # the bad payloads changed nothing
        assert session.running
    finally:
        bridge.close()
        session.close()
