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
    with pytest.raises(PayloadError, match="JPEG or PNG image as raw bytes; 5 bytes are neither"):
        parse_frame(b"hello")
    with pytest.raises(PayloadError, match="did not decode"):
        parse_frame(jpeg.tobytes()[:300])  # a header, then the data cut short
    pose = parse_pose(b'{"position_m": [0, 0, 1.6], "quat_wxyz": [2, 0, 0, 0]}')
    assert pose.tolist() == [0, 0, 1.6, 1, 0, 0, 0]  # the quaternion normalised
    for data, message in ((b'{"position_m": [0, 0]}', "ego/pose is"), (b'{"position_m": [0, 0, 1], "quat_wxyz": [0, 0, 0, 0]}',
                          "quaternion of norm 1"), (b"[1]", "must be an object"),
                          (b'{"position_m": [0, 0, 1], "quat_wxyz": [1e308, 1e308, 0, 0]}', "got norm inf"),
                          (b'{"position_m": [1e308, 0, 1], "quat_wxyz": [1, 0, 0, 0]}', "beyond 100 m of the origin"),
                          (b'{"position_m": [0, 0, NaN], "quat_wxyz": [1, 0, 0, 0]}', "finite numbers"),
                          (b'{"position_m": [0, 0, 1e999], "quat_wxyz": [1, 0, 0, 0]}', "finite numbers")):
        with pytest.raises(PayloadError, match=message):
            parse_pose(data)


def _png_header(width: int, height: int) -> bytes:
    """A PNG's signature and IHDR chunk (no image data): what an image bomb's header says."""
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
            + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))


def test_image_sizes_come_from_headers_and_big_ones_are_refused_undecoded():
    import cv2

    from app.zenoh_bridge import image_size

    image = np.zeros((48, 64, 3), np.uint8)
    for ext, flags in ((".png", []), (".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])):
        assert image_size(cv2.imencode(ext, image, flags)[1].tobytes()) == (64, 48)
    assert image_size(_png_header(8000, 8000)) == (8000, 8000)
    with pytest.raises(PayloadError, match="8000 x 8000 px refused undecoded; the limit is 4096 x 4096"):
        parse_frame(_png_header(8000, 8000) + bytes(180_000))
    with pytest.raises(PayloadError, match="a JPEG without a frame header"):
        image_size(b"\xff\xd8\xff\xd9")
    with pytest.raises(PayloadError, match="PNG without its IHDR"):
        image_size(b"\x89PNG\r\n\x1a\n")


def test_ids_are_echoed_even_when_the_payload_is_refused():
    with pytest.raises(PayloadError) as refused:
        parse_prompt(b'{"text": 5, "id": 7}')
    assert refused.value.request_id == 7
    with pytest.raises(PayloadError, match="ego/pose is") as refused:
        parse_pose(b'{"position_m": "here", "id": "p1"}')
    assert refused.value.request_id == "p1"
    with pytest.raises(PayloadError, match='"id" is a string of at most 200 characters'):
        parse_prompt(b'{"text": "bow", "id": {"a": 1}}')
    with pytest.raises(PayloadError, match="nested too deep"):
        parse_command(b'{"cmd": ' + b"[" * 10_000 + b"]" * 10_000 + b"}")


def test_the_deployment_example_is_a_zenoh_config():
    import zenoh

    from pathlib import Path

    from app.zenoh_bridge import config_endpoints, default_config, load_config

    config = zenoh.Config.from_file(str(Path(__file__).parents[1] / "docs" / "zenoh_deployment.json5"))
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"
    # what the app prints is where it really listens / connects
    assert config_endpoints(load_config(Path(__file__).parents[1] / "docs" / "zenoh_deployment.json5")) == (
        "connect tls/router.lab.example:7447")
    assert config_endpoints(default_config("tcp/127.0.0.1:7501")) == "listen tcp/127.0.0.1:7501"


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
        assert answered[0]["stepping"] is False and answered[0]["walks"] == 0  # raising the hands: no walk
        assert answered[0]["stand_in"] is None and answered[0]["reference_lag_m"] == 0.0
        assert answered[0]["kicking"] is False and answered[0]["blocked_by"] is None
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
    z.put("egoprimo/g1/ego/frame", bytes.fromhex(sys.argv[2]) + bytes(180_000))  # a PNG header: 8000 x 8000
    time.sleep(1.0)
    print(json.dumps(errors))
    z.close()
''')


@pytest.mark.slow
def test_frames_and_head_poses_over_zenoh_are_the_egocentric_source(tmp_path):
    with bridged_session(source="zenoh") as (session, port):
        errors = run_client(tmp_path, EGO_CLIENT, port, _png_header(8000, 8000).hex())
        assert [e["error"] for e in errors] == [
            "ego/frame takes a JPEG or PNG image as raw bytes; 10 bytes are neither",
            "ego/frame of 8000 x 8000 px refused undecoded; the limit is 4096 x 4096"], errors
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
        # two frames in one control tick (or while the loop is held up): both taken, stamped in order
        frame = np.full((120, 160, 3), 90, np.uint8)
        t1, t2 = session.push_ego_frame(frame), session.push_ego_frame(frame)
        assert t2 > t1 and session.pushed_frames == 22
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


# ----------------------------------------------------------------------------- what the network may not do
# One live session for the tests below (its start-up is most of a test's time): the shipped model, the
# sim camera as its source (so pushed frames are refused), recordings written under a tmp folder.


@pytest.fixture(scope="module")
def network_session(tmp_path_factory):
    from app.live_session import LiveSession, SessionConfig
    from app.zenoh_bridge import ZenohBridge, default_config
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.model_process import ModelProcess

    recordings = tmp_path_factory.mktemp("recordings")
    port = _free_port()
    session = LiveSession(ModelProcess(shipped_checkpoint_dir()), SessionConfig(recordings_dir=recordings),
                          say=lambda text: None)
    session.start()
    bridge = ZenohBridge(session, config=default_config(f"tcp/127.0.0.1:{port}"))
    bridge.start()
    try:
        yield session, bridge, port, recordings
    finally:
        bridge.close()
        session.close()


RECORD_CLIENT = textwrap.dedent('''
    import json, sys, time, zenoh
    port = sys.argv[1]
    z = connect(port)
    seen = []
    subs = [z.declare_subscriber(f"egoprimo/g1/{k}", lambda s, k=k: seen.append([k, json.loads(s.payload.to_bytes())]))
            for k in ("status", "error")]
    time.sleep(1.0)
    for k, line in enumerate(sys.argv[2:]):
        z.put("egoprimo/g1/cmd", json.dumps({"cmd": line, "id": k}))
        time.sleep(0.4)
    time.sleep(0.5)
    print(json.dumps([[key, m] for key, m in seen if "id" in m]))
    z.close()
''')


@pytest.mark.slow
def test_record_over_zenoh_names_no_path_and_never_overwrites(network_session, tmp_path):
    session, _, port, recordings = network_session
    outside = tmp_path / "outside"
    taken = recordings / "take.mcap"
    taken.write_bytes(b"an earlier take")
    lines = [f"/record start {outside / 'f.mcap'}", "/record start ../f.mcap", "/record start take", "/record stop",
             "/record start take.mcap", "/record stop"]
    answers = run_client(tmp_path, RECORD_CLIENT, port, *lines)
    by_id = {m["id"]: (key, m.get("error") or m.get("answer")) for key, m in answers if "error" in m or "answer" in m}
    assert "takes a bare file name" in by_id[0][1] and by_id[0][0] == "error"
    assert "takes a bare file name" in by_id[1][1] and by_id[1][0] == "error"
    assert by_id[2] == ("status", "recording to take-2.mcap")  # the name was taken: a new one, and no folder named
    assert by_id[4] == ("status", "recording to take-3.mcap")
    assert not outside.exists() and not (tmp_path / "f.mcap").exists() and not (recordings.parent / "f.mcap").exists()
    assert taken.read_bytes() == b"an earlier take"
    assert sorted(p.name for p in recordings.iterdir()) == ["take-2.mcap", "take-3.mcap", "take.mcap"]
    from mcap.reader import make_reader

    with open(recordings / "take-2.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count > 0  # closed by /record stop


BOMB_CLIENT = textwrap.dedent('''
    import json, sys, time, zenoh
    port, bomb = sys.argv[1], bytes.fromhex(sys.argv[2]) + bytes(187_000)  # a PNG header saying 8000 x 8000
    z = connect(port)
    errors, stops = [], []
    sub_e = z.declare_subscriber("egoprimo/g1/error", lambda s: errors.append((time.time(), json.loads(s.payload.to_bytes()))))
    sub_s = z.declare_subscriber("egoprimo/g1/status", lambda s: stops.append(time.time())
                                 if json.loads(s.payload.to_bytes()).get("id") == "stop" else None)
    time.sleep(1.0)
    put = lambda key, payload: z.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    for _ in range(6):
        put("egoprimo/g1/ego/frame", bomb)
    kinds = [("prompt", lambda k: json.dumps({"text": 5, "id": k})),
             ("cmd", lambda k: json.dumps({"cmd": "/fly\\u001b[2J", "id": k})),
             ("cmd", lambda k: json.dumps({"cmd": "/steps 100", "id": k})),
             ("cmd", lambda k: json.dumps({"cmd": "/quit", "id": k})),
             ("ego/pose", lambda k: json.dumps({"position_m": [1e308, 0, 0], "quat_wxyz": [1, 0, 0, 0], "id": k})),
             ("prompt", lambda k: json.dumps({"text": "wave\\u001b[2J", "id": k})),
             ("prompt", lambda k: "[" * 3000 + "]" * 3000),  # not an object: a prompt of brackets, too long
             ("cmd", lambda k: '{"cmd": ' + "[" * 5000 + "]" * 5000 + "}")]  # nested too deep: no id to read
    sent, stop_sent = {}, None
    for k in range(2000):
        key, make = kinds[k % len(kinds)]
        sent[k] = time.time()
        put(f"egoprimo/g1/{key}", make(k))
        if k == 1000:
            stop_sent = time.time()
            put("egoprimo/g1/cmd", json.dumps({"cmd": "/stop", "id": "stop"}))
    last_sent = time.time()
    while len(errors) < 2006 and time.time() < last_sent + 30:
        time.sleep(0.05)
    time.sleep(0.5)
    late = [t - sent[e["id"]] for t, e in errors if isinstance(e.get("id"), int) and t - sent[e["id"]] > 5.0]
    print(json.dumps({"errors": len(errors), "with_id": sum(isinstance(e.get("id"), int) for _, e in errors),
                      "ids": sorted(e["id"] for _, e in errors if "id" in e and e["id"] != "stop")[:3] + [
                          e["error"][:80] for _, e in errors if "id" not in e][:3],
                      "late": late[:5], "last_answer_after_last_send_s": max(t for t, _ in errors) - last_sent,
                      "stop_s": stops[0] - stop_sent if stops else None,
                      "messages": sorted({e["error"][:200] for _, e in errors})}))
    z.close()
''')


@pytest.mark.slow
def test_image_bombs_and_malformed_payloads_neither_stall_the_answers_nor_stop(network_session, tmp_path):
    """Six PNGs whose headers say 8000 x 8000, then 2,000 malformed payloads with /stop among them:
    every payload is answered within 5 s of being sent (with its id where it has one), /stop acts
    within 0.5 s, and nothing reaches the terminal's escape sequences or a traceback."""
    session, bridge, port, _ = network_session
    ticks_before = session.ticks
    report = run_client(tmp_path, BOMB_CLIENT, port, _png_header(8000, 8000).hex())
    assert report["errors"] == 2006, report
    assert report["with_id"] == 1500 and report["late"] == [], report  # 6 of 8 kinds carry an id
    assert report["last_answer_after_last_send_s"] < 5.0, report
    assert report["stop_s"] is not None and report["stop_s"] < 0.5, report
    messages = "\n".join(report["messages"])
    for expected in ("this session's egocentric source is sim", "/steps from Zenoh takes at most 16",
                     "/quit is the terminal's", "beyond 100 m of the origin", "control characters",
                     "nested too deep", "prompt too long", '"text" is missing or not a string'):
        assert expected in messages, (expected, messages)
    assert session.engine.status().holding and session.running and session.ticks > ticks_before
    assert session.engine.status().steps == 5  # /steps 100 changed nothing


FLOOD_PROMPTS_CLIENT = textwrap.dedent('''
    import json, sys, time, zenoh
    port, seconds = sys.argv[1], float(sys.argv[2])
    z = connect(port)
    plans = []
    def on_plan(s):
        m = json.loads(s.payload.to_bytes())
        plans.append((time.time(), m["prompt"], m["task"], m["latency_ms"] / 1e3))
    sub = z.declare_subscriber("egoprimo/g1/motion", on_plan)
    time.sleep(1.0)
    prompts = ["wave your right hand", "squat down", "raise both hands", "bow", "clap your hands"]
    start, k = time.time(), 0
    while time.time() < start + seconds:  # 50 prompts a second
        z.put("egoprimo/g1/prompt", json.dumps({"text": prompts[k % len(prompts)], "id": k}))
        k += 1
        time.sleep(max(0.0, start + k / 50 - time.time()))
    last = "kick the ball with your left foot"
    z.put("egoprimo/g1/prompt", last)
    last_sent = time.time()
    def answered():  # the generation for the last prompt (forecasts after it carry its prompt too)
        return next(((t, s) for t, p, task, s in plans if t >= last_sent and p == last and task == "gen"), None)
    while time.time() < last_sent + 10 and answered() is None:
        time.sleep(0.01)
    answer = answered()
    print(json.dumps({"sent": k + 1, "plans_during": sum(start < t < last_sent for t, *_ in plans),
                      "last_answered_s": None if answer is None else answer[0] - last_sent,
                      "last_plan_started_s": None if answer is None else answer[0] - answer[1] - last_sent,
                      "plans_after": [[round(t - last_sent, 3), p, s] for t, p, _, s in plans if t > last_sent - 1]}))
    z.close()
''')


@pytest.mark.slow
def test_a_prompt_flood_keeps_plans_coming_and_ends_in_the_last_prompt(network_session, tmp_path):
    session, _, port, _ = network_session
    report = run_client(tmp_path, FLOOD_PROMPTS_CLIENT, port, 10.0)
    assert report["sent"] >= 450, report  # ~50 a second for 10 s
    assert report["plans_during"] >= 5, report  # plans complete during the flood (each prompt does not cancel the last)
    # the last prompt is planned as soon as the flood is over (the quiet time, 0.1 s, and a cancelled model call),
    # and its motion arrives within 1 s of the flood's end (bench/prompt_flood.py: median 0.67 s, max 0.81 s here)
    assert report["last_answered_s"] is not None and report["last_plan_started_s"] < 0.5, report
    assert report["last_answered_s"] < 1.0, report
    assert session.engine.status().prompt == "kick the ball with your left foot"


@pytest.mark.slow
def test_the_fuzz_benchmarks_payloads_are_each_answered(network_session, tmp_path):
    """bench/zenoh_fuzz.py's sending side, 16 kinds of malformed payload, against the session:
    every one answered (matched by id or in order per key), none late, the session running."""
    from pathlib import Path

    session, bridge, port, _ = network_session
    script = Path(__file__).parents[1] / "bench" / "zenoh_fuzz.py"
    out = subprocess.run([sys.executable, str(script), "--client-port", str(port), "--payloads", "480", "--rate", "0"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(report["kinds"]) == 16 and report["sent"] == 480, report
    assert report["answered"] == 480 and report["unmatched_answers"] == 0 and report["late"] == 0, report
    assert session.running and session.engine.model.alive


def test_terminal_echo_shows_control_characters_as_escapes():
    from app.live_session import terminal_safe

    assert terminal_safe("zenoh > wave\x1b[2J\x07 ok\nnext") == "zenoh > wave\\x1b[2J\\x07 ok\nnext"
    assert terminal_safe("plain text, été") == "plain text, été"


def test_recording_names_never_overwrite(tmp_path):
    from app.live_session import free_recording_path

    assert free_recording_path(tmp_path, "take.mcap") == tmp_path / "take.mcap"
    (tmp_path / "take.mcap").write_bytes(b"")
    (tmp_path / "take-2.mcap").write_bytes(b"")
    assert free_recording_path(tmp_path, "take.mcap") == tmp_path / "take-3.mcap"
