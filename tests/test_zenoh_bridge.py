"""app/zenoh_bridge.py: payload parsing, and a second process steering a live session over a
real Zenoh session on loopback (prompts in, status and errors out, malformed payloads answered)."""

import contextlib
import json
import os
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from app.zenoh_bridge import PayloadError, parse_command, parse_frame, parse_pose, parse_prompt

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


def test_ego_payloads_parse_or_say_what_is_wrong():
    import cv2

    image = np.zeros((48, 64, 3), np.uint8)
    image[..., 0] = 200  # red, in RGB
    ok, jpeg = cv2.imencode(".jpg", image[..., ::-1])
    decoded = parse_frame(jpeg.tobytes())
    assert decoded.shape == (48, 64, 3) and decoded[..., 0].mean() > 150 > decoded[..., 2].mean()
    with pytest.raises(PayloadError, match="JPEG or PNG image as raw bytes; 5 bytes did not decode"):
        parse_frame(b"hello")
    pose = parse_pose(b'{"position_m": [0, 0, 1.6], "quat_wxyz": [2, 0, 0, 0]}')
    assert pose.tolist() == [0, 0, 1.6, 1, 0, 0, 0]  # the quaternion normalised
    for data, message in ((b'{"position_m": [0, 0]}', "ego/pose is"), (b'{"position_m": [0, 0, 1], "quat_wxyz": [0, 0, 0, 0]}',
                          "non-zero quaternion"), (b"[1]", "must be an object")):
        with pytest.raises(PayloadError, match=message):
            parse_pose(data)


def test_the_deployment_example_is_a_zenoh_config():
    import zenoh

    from pathlib import Path

    config = zenoh.Config.from_file(str(Path(__file__).parents[1] / "docs" / "zenoh_deployment.json5"))
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def bridged_session(source: str = "sim"):
    """A live session (the shipped model in its process) with its bridge on a free loopback port."""
    from app.live_session import LiveSession, SessionConfig
    from app.zenoh_bridge import ZenohBridge, default_config
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.model_process import ModelProcess

    port = _free_port()
    session = LiveSession(ModelProcess(shipped_checkpoint_dir()), SessionConfig(), source=source,
                          say=lambda text: None)
    session.start()
    bridge = ZenohBridge(session, config=default_config(f"tcp/127.0.0.1:{port}"))
    bridge.start()
    try:
        yield session, port
    finally:
        bridge.close()
        session.close()


def run_client(tmp_path, code: str, *args) -> object:
    """Run a client script in its own process (its own Zenoh session); the JSON of its last line."""
    script = tmp_path / "client.py"
    script.write_text(CONNECT + code)
    out = subprocess.run([sys.executable, str(script), *map(str, args)], capture_output=True, text=True, timeout=90)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


# every client script: its own Zenoh session, a peer that connects to the bridge's port
CONNECT = textwrap.dedent('''
    import json, zenoh
    def connect(port):
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        return zenoh.open(config)
''')


CLIENT = textwrap.dedent('''
    import json, sys, time, zenoh
    port = sys.argv[1]
    z = connect(port)
    seen = {"status": [], "error": [], "motion": [], "robot/state": []}
    subs = [z.declare_subscriber(f"egoprimo/g1/{k}", lambda s, k=k: seen[k].append(json.loads(s.payload.to_bytes())))
            for k in seen]
    time.sleep(1.0)
    info = [json.loads(r.ok.payload.to_bytes()) for r in z.get("egoprimo/g1/info") if r.ok is not None]
    block = zenoh.CongestionControl.BLOCK  # put's default drops under load (the 1 MB payload, say): send every one
    z.put("egoprimo/g1/prompt", json.dumps({"text": "raise both hands", "id": 42}), congestion_control=block)
    for payload in (b"\\xff\\xfe", b"{nope", b'{"cmd": 3}', b"x" * (1024 * 1024)):
        z.put("egoprimo/g1/prompt", payload, congestion_control=block)
    z.put("egoprimo/g1/cmd", json.dumps({"cmd": "/fly", "id": "c1"}), congestion_control=block)
    z.put("egoprimo/g1/ego/pose", json.dumps({"position_m": [0, 0, 1.5], "quat_wxyz": [1, 0, 0, 0]}),
          congestion_control=block)
    deadline = time.time() + 20
    while time.time() < deadline and not any(m["prompt"] == "raise both hands" for m in seen["motion"]):
        time.sleep(0.05)
    time.sleep(1.5)
    seen["info"] = info
    seen["robot/state"] = seen["robot/state"][-3:]
    seen["motion"] = [m for m in seen["motion"] if m["prompt"] == "raise both hands"][:1]
    print(json.dumps(seen))
    z.close()
''')


@pytest.mark.slow
def test_a_second_process_prompts_the_session_over_zenoh(tmp_path):
    with bridged_session() as (session, port):
        seen = run_client(tmp_path, CLIENT, port)
        answered = [s for s in seen["status"] if s.get("id") == 42]
        assert answered and answered[0]["prompt"] == "raise both hands"
        assert "re-planning now" in answered[0]["answer"]
        motion = seen["motion"][0]  # the plan answering the prompt, as it went out
        joints = np.array(motion["joints_m"])
        assert joints.shape == (motion["n_frames"], 24, 3) and motion["fps"] == 30.0 and motion["task"] == "gen"
        assert np.array(motion["pose_aa_rad"]).shape == (motion["n_frames"], 24, 3)
        wrists_over_head = (joints[:, [20, 21], 2] - joints[:, [15], 2]).max(axis=0)  # (2,) m, at best
        assert (wrists_over_head > -0.15).all(), wrists_over_head  # both hands raised to the head or above
        states = seen["robot/state"]
        assert len(states) == 3 and all(len(s["joint_pos_rad"]) == 29 and len(s["base_quat_wxyz"]) == 4 for s in states)
        assert 0.6 < states[-1]["base_pos_m"][2] < 0.9 and states[-1]["time_s"] > states[0]["time_s"]
        info = seen["info"][0]
        assert info["product"] == "egoprimo" and info["source"] == "sim" and len(info["joint_names"]) == 29
        assert "egoprimo/g1/ego/frame" in info["keys"]["in"] and "egoprimo/g1/motion" in info["keys"]["out"]
        errors = seen["error"]
        assert len(errors) == 6, errors
        assert any(e["key"] == "egoprimo/g1/ego/pose" and "only when started with `egoprimo run --source zenoh`"
                   in e["error"] for e in errors)
        assert any("not UTF-8" in e["error"] for e in errors)
        assert any("not valid JSON" in e["error"] for e in errors)
        assert any("limit is 65536" in e["error"] for e in errors)
        assert any(e.get("id") == "c1" and "unknown command '/fly'" in e["error"] for e in errors)
        assert session.engine.status().prompt == "raise both hands"  # the bad payloads changed nothing
        assert session.running


EGO_CLIENT = textwrap.dedent('''
    import json, sys, time, zenoh, cv2, numpy as np
    port = sys.argv[1]
    z = connect(port)
    errors = []
    sub = z.declare_subscriber("egoprimo/g1/error", lambda s: errors.append(json.loads(s.payload.to_bytes())))
    time.sleep(1.0)
    for k in range(20):  # 2 s of a 160 x 120 camera at 10 fps, walking forward
        image = np.full((120, 160, 3), 40 + 8 * k, np.uint8)
        z.put("egoprimo/g1/ego/frame", cv2.imencode(".jpg", image)[1].tobytes())
        z.put("egoprimo/g1/ego/pose", json.dumps({"position_m": [0.05 * k, 0, 1.6], "quat_wxyz": [1, 0, 0, 0]}))
        time.sleep(0.1)
    z.put("egoprimo/g1/ego/frame", b"not a jpeg")
    time.sleep(1.0)
    print(json.dumps(errors))
    z.close()
''')


@pytest.mark.slow
def test_frames_and_head_poses_over_zenoh_are_the_egocentric_source(tmp_path):
    with bridged_session(source="zenoh") as (session, port):
        errors = run_client(tmp_path, EGO_CLIENT, port)
        assert len(errors) == 1 and "did not decode" in errors[0]["error"], errors
        assert session.pushed_frames == 20 and session.pushed_poses == 20
        ego, t_now = session.engine.ego, session.clock_s
        deadline = time.monotonic() + 10.0  # the encoder runs on its own thread: a loaded machine leaves frames queued
        while ego.encoded + ego.dropped < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        times, features = ego.frames_between(t_now - 60.0, t_now + 10.0)
        # every frame encoded is in the buffer; one the encoder fell > 8 behind on was dropped and counted
        assert ego.encoded + ego.dropped == 20 and len(times) == ego.encoded >= 15, (ego.encoded, ego.dropped)
        assert features.shape[1] == 1280 and (np.diff(times) > 0).all()
        assert session.latest_ego[1].shape == (128, 128, 3)  # centre-cropped and resized
        assert "20 frames and 20 head poses" in session.handle("/source").text
        assert session.handle("/mode mimic").ok  # a wearer's stream: mimic is allowed


FLOOD_CLIENT = textwrap.dedent('''
    import json, random, sys, time, zenoh
    port, n = sys.argv[1], int(sys.argv[2])
    z = connect(port)
    errors = []
    sub = z.declare_subscriber("egoprimo/g1/error", lambda s: errors.append(json.loads(s.payload.to_bytes())))
    time.sleep(1.0)
    rng = random.Random(0)
    def random_bytes():  # never UTF-8: it starts with a byte no UTF-8 text has
        return b"\\xff" + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 200)))
    wrong_json = [b"{nope", b'{"text": 5}', b'{"cmd": null}', b'{"text": ["wave"]}', b"{}", b'{"text": "wave"',
                  b'{"id": 1}']
    commands = [b"/fly", b'{"cmd": "/dance", "id": 3}', b"/steps abc", b"/steps 0", b"/mode fly", b"/record",
                b"/record pause", b"/source webcam", b"/quit", b"stop", b'{"cmd": "/mode"}x']
    prompts = [b"x" * (1024 * 1024), b"   ", b"wave\\x07", b"y" * 400, b"\\x00"]
    poses = [b'{"position_m": [0, 0]}', b"[1]", b'{"position_m": [0, 0, 1], "quat_wxyz": [0, 0, 0, 0]}']
    sent = 0
    put = lambda key, payload: z.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    for k in range(n):
        kind = k % 5
        if kind == 0:
            put(rng.choice(["egoprimo/g1/prompt", "egoprimo/g1/cmd", "egoprimo/g1/ego/frame"]), random_bytes())
        elif kind == 1:
            put(rng.choice(["egoprimo/g1/prompt", "egoprimo/g1/cmd", "egoprimo/g1/ego/pose"]), rng.choice(wrong_json))
        elif kind == 2:
            put("egoprimo/g1/cmd", rng.choice(commands))
        elif kind == 3:
            put("egoprimo/g1/prompt", prompts[(k // 5) % len(prompts)] if k % 50 != 3 else prompts[0])
        else:
            put(rng.choice(["egoprimo/g1/ego/pose", "egoprimo/g1/ego/frame"]), rng.choice(poses))
        sent += 1
        if k % 100 == 99:
            time.sleep(0.05)
    deadline = time.time() + 60
    while len(errors) < sent and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    print(json.dumps({"sent": sent, "errors": len(errors), "keys": sorted({e["key"] for e in errors})}))
    z.close()
''')


def _seeded_lockstep_run(text_encoder, checkpoint, flood_port: int | None, tmp_path):
    """4 s of a lockstep session (its clock waits for each re-plan), "raise both hands" at 1 s;
    with flood_port, a second process sends 1,000 malformed payloads meanwhile. Returns the
    SMPL joints and the robot's joint angles at every 1/30 s, and the flood's report."""
    from app.live_session import LiveSession, SessionConfig
    from app.zenoh_bridge import ZenohBridge, default_config
    from engine.model_process import InProcessModel

    session = LiveSession(InProcessModel(checkpoint, text_encoder=text_encoder), SessionConfig(lockstep=True),
                          say=lambda text: None)
    bridge = client = None
    reference, robot = [], []
    try:
        session.start(threaded=False)
        if flood_port is not None:
            bridge = ZenohBridge(session, config=default_config(f"tcp/127.0.0.1:{flood_port}"))
            bridge.start()
            script = tmp_path / "flood.py"
            script.write_text(CONNECT + FLOOD_CLIENT)
            client = subprocess.Popen([sys.executable, str(script), str(flood_port), "1000"], stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True)
            time.sleep(1.5)  # connected: the flood comes while the clock runs
        for k in range(1, 121):
            if k == 30:
                assert session.handle("raise both hands").ok
            session.step_until(k / 30.0)
            reference.append(session.engine.joints_at(session.clock_s))
            robot.append(session.sim.observe().joint_pos_rad.copy())
        report = None
        if client is not None:
            stdout, stderr = client.communicate(timeout=120)
            assert client.returncode == 0, stderr
            report = json.loads(stdout.strip().splitlines()[-1])
        status = session.engine.status()
        assert status.prompt == "raise both hands" and status.errors == 0 and session.tracker.falls == 0
        return np.array(reference), np.array(robot), report
    finally:
        if client is not None and client.poll() is None:
            client.kill()
        if bridge is not None:
            bridge.close()
        session.close()


@pytest.mark.slow
def test_a_thousand_malformed_payloads_change_nothing(tmp_path):
    """Every one is answered on the error key, and the session moves exactly as the same
    seeded session without them: the same SMPL motion and the same robot, frame by frame."""
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.encoders import TextEncoder

    text_encoder = TextEncoder()
    checkpoint = load_checkpoint(shipped_checkpoint_dir())
    quiet_ref, quiet_robot, _ = _seeded_lockstep_run(text_encoder, checkpoint, None, tmp_path)
    flood_ref, flood_robot, report = _seeded_lockstep_run(text_encoder, checkpoint, _free_port(), tmp_path)
    assert report["sent"] == 1000 and report["errors"] == 1000, report
    assert set(report["keys"]) == {f"egoprimo/g1/{k}" for k in ("prompt", "cmd", "ego/frame", "ego/pose")}
    np.testing.assert_array_equal(flood_ref, quiet_ref)
    np.testing.assert_array_equal(flood_robot, quiet_robot)
    rise = quiet_ref[-1, [20, 21], 2] - quiet_ref[0, [20, 21], 2]
    assert (rise > 0.3).all(), rise  # the prompt was answered (both runs moved the same, and they moved)
