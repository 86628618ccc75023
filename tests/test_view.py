"""The browser view: a real viser server on loopback, a real headless Chromium (Debian's
`chromium`; `.ci/run` installs it and sets EGOPRIMO_REQUIRE_BROWSER=1, so CI cannot skip
these), the real live session behind it, in the default furnished room (robot.world)."""

import os
import time

import numpy as np
import pytest

from app.headless_browser import HeadlessBrowser, find_chromium
from app.view import BrowserView, body_meshes, skeleton_segments
from engine.skeleton import PARENTS
from test_zenoh_bridge import _free_port

os.environ.setdefault("MUJOCO_GL", "egl")

needs_browser = pytest.mark.skipif(
    find_chromium() is None and os.environ.get("EGOPRIMO_REQUIRE_BROWSER") != "1",
    reason="no Chromium here (apt-get install chromium); CI requires it")


def test_body_meshes_are_the_robots_visual_meshes_and_no_walls():
    from robot.sim import SimulatedG1

    with SimulatedG1(realtime=False) as sim:
        meshes = body_meshes(sim.model)
    robot = [m for m in meshes if m.body != 0]
    assert len(robot) == len(meshes) == 35  # the G1's 35 visual meshes; the room's planes are the grid
    assert all(m.faces.max() < len(m.vertices) and m.vertices.dtype == np.float32 for m in meshes)
    assert sum(len(m.vertices) for m in meshes) > 100_000


def _push_ball(sim, velocity_m_s) -> str:
    """Set the default scene's ball rolling; its name."""
    import mujoco

    joint = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_JOINT, "obj3_ball_free")
    sim.data.qvel[sim.model.jnt_dofadr[joint]:sim.model.jnt_dofadr[joint] + 3] = velocity_m_s
    return "obj3_ball"


def test_the_page_draws_the_room_and_its_objects_and_moves_the_free_ones():
    import mujoco

    from app.view import _ServedPage
    from engine.scene import object_body_name, object_parts
    from robot.sim import SimulatedG1
    from robot.world import default_scene

    with SimulatedG1(default_scene(), realtime=False) as sim:
        page = _ServedPage("127.0.0.1", _free_port(), update_hz=30.0)
        page._serve(sim.model, sim.scene)
        try:
            scene = page.scene
            for i, obj in enumerate(sim.scene.objects):  # every part of every object, in its colour and size
                body = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, object_body_name(i, obj))
                np.testing.assert_allclose(scene.bodies[body].position, obj.pos, atol=1e-6)
                for part in object_parts(obj):
                    mesh = scene.meshes[f"{object_body_name(i, obj)}_{part.name}"]
                    colour = [255 * min(1.0, c * part.shade) for c in obj.rgba[:3]]
                    np.testing.assert_allclose(mesh.color, colour, atol=1.0)
                    extent = np.ptp(mesh.vertices, axis=0) / 2
                    np.testing.assert_allclose(extent, part.half * 3 if part.type == "sphere" else part.half, rtol=0.02)
                    np.testing.assert_allclose(mesh.position, part.pos, atol=1e-6)
            moving = {mujoco.mj_id2name(sim.model, mujoco.mjtObj.mjOBJ_BODY, b) for b in scene.moving_bodies}
            assert {"obj2_box", "obj3_ball", "pelvis"} <= moving and not moving & {"obj0_table", "obj1_chair"}
            assert sim.scene.room.walls[0].rgb1 != sim.scene.room.walls[1].rgb1  # the blue-grey wall ahead
            ball = _push_ball(sim, (2.0, 0.0, 0.0))
            sim.step(250)
            scene.draw(sim.data.xpos, sim.data.xquat, None)
            ball_body = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, ball)
            np.testing.assert_allclose(scene.bodies[ball_body].position, sim.object_poses()[ball][:3], atol=0.01)
            assert scene.bodies[ball_body].position[0] > 1.9  # rolled on from 1.4 m
        finally:
            page.close()


def _recording(path, scene, seconds=1.0, push=None):
    """A recording as a session writes one (robot state, motion, scene poses at 30 Hz) of a
    simulated G1 standing in `scene` under its PD gains, the ball pushed at the start."""
    from app.recording import SessionRecorder
    from robot.sim import SimulatedG1

    recorder = SessionRecorder(path, scene=scene)
    with SimulatedG1(scene, realtime=False) as sim:
        if push is not None:
            _push_ball(sim, push)
        while sim.time_s < seconds:
            t = sim.time_s
            recorder.motion(t, np.zeros((24, 3)), np.zeros(3), np.zeros((24, 3)))
            recorder.robot_state(t, sim.observe())
            if sim.object_names:
                recorder.scene_poses(t, sim.object_poses())
            for _ in range(17):
                sim.act(sim.pd_torques(sim.stand_joint_pos_rad))
                sim.step()
    recorder.close()
    return path


def test_a_replay_puts_the_objects_where_the_recording_has_them(tmp_path):
    import mujoco

    from app.recording import read_recording
    from app.view import ReplayView
    from robot.world import default_scene

    recording = read_recording(_recording(tmp_path / "s.mcap", default_scene(), push=(1.5, 0.5, 0.0)))
    view = ReplayView(recording, port=_free_port())
    assert view.world.objects == default_scene().objects and view.world.free == (False, False, True, True)
    times, names, poses = recording.object_poses()
    ball = names.index("obj3_ball")
    body = mujoco.mj_name2id(view.model, mujoco.mjtObj.mjOBJ_BODY, "obj3_ball")
    for t in (0.0, 0.5, 0.9):
        k = int(np.searchsorted(times, t, side="right") - 1)
        position, quat = view.body_poses(t)
        np.testing.assert_allclose(position[body], poses[k, ball, :3], atol=1e-6)
        np.testing.assert_allclose(quat[body], poses[k, ball, 3:], atol=1e-5)
    assert view.body_poses(0.9)[0][body][0] > view.body_poses(0.0)[0][body][0] + 0.5  # it rolled
    view.start()  # the page is served with the recorded room
    try:
        assert "obj0_table_top" in view.scene.meshes and body in view.scene.moving_bodies
    finally:
        view.close()


def test_a_recording_made_before_scenes_replays_in_the_empty_room(tmp_path):
    from app.recording import SessionRecorder, read_recording
    from app.view import ReplayView
    from engine.scene import Scene

    path = _recording(tmp_path / "old.mcap", None)  # as recordings were: no /scene channels
    recording = read_recording(path)
    assert recording.scene() is None and len(recording.object_poses()[0]) == 0
    view = ReplayView(recording, port=_free_port())
    assert view.world is None and all(not name.startswith("obj") for name in (
        view.model.body(b).name for b in range(view.model.nbody)))
    position, _ = view.body_poses(0.5)
    assert position.shape == (view.model.nbody, 3)
    SessionRecorder(tmp_path / "empty.mcap", scene=Scene()).close()
    assert read_recording(tmp_path / "empty.mcap").scene().objects == ()


def test_skeleton_segments_join_each_joint_to_its_parent():
    joints = np.arange(72, dtype=float).reshape(24, 3)
    segments = skeleton_segments(joints)
    assert segments.shape == (23, 2, 3)
    np.testing.assert_array_equal(segments[0], joints[[PARENTS[1], 1]])


def _png_pixels(png: bytes) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)  # (H, W, 3) BGR


@pytest.mark.slow
@needs_browser
def test_a_recorded_session_plays_and_scrubs_on_a_timeline(tmp_path, capsys):
    from app.live_session import LiveSession, SessionConfig
    from app.recording import read_recording
    from app.view import ReplayView
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.model_process import InProcessModel

    path = tmp_path / "session.mcap"
    session = LiveSession(InProcessModel(load_checkpoint(shipped_checkpoint_dir())), SessionConfig(lockstep=True),
                          say=lambda text: None)
    try:
        session.start(threaded=False)
        session.start_recording(path)
        ball = _push_ball(session.sim, (1.0, 0.8, 0.0))  # the default room's ball, rolling off to the left
        session.step_until(0.5)
        session.handle("raise both hands")
        session.step_until(4.0)
        session.stop_recording()
    finally:
        session.close()
    recording = read_recording(path)
    view = ReplayView(recording, port=_free_port())
    view.start()
    try:
        with HeadlessBrowser(width=960, height=600) as browser:  # WebGL in software: fewer pixels, less CPU
            browser.open(view.url)
            browser.wait_for("document.body && document.body.innerText.includes('Time (s)')", timeout_s=120,
                             what="the timeline")
            text = browser.evaluate("document.body.innerText")
            assert "Play" in text and "Pause" in text and "head camera" in text
            times, base_pos, _, _ = recording.robot_joint_positions()
            pelvis = min(view.scene.robot_bodies)  # the G1's root body
            for t in (0.2, 3.5, 1.0):  # scrub: the robot is drawn where the recording has it
                view.seek(t)
                k = int(np.searchsorted(times, t, side="right") - 1)
                np.testing.assert_allclose(view.scene.bodies[pelvis].position, base_pos[k], atol=1e-9)
                assert abs(view.slider.value - t) < 0.051
            assert "raise both hands" in view.command_text.content  # the commands typed by then
            object_times, names, poses = recording.object_poses()
            ball_body = view.model.body(ball).id
            for t in (0.2, 2.0):  # and the ball where it rolled
                view.seek(t)
                k = int(np.searchsorted(object_times, t, side="right") - 1)
                np.testing.assert_allclose(view.scene.bodies[ball_body].position, poses[k, names.index(ball), :3],
                                           atol=1e-6)
            assert view.scene.bodies[ball_body].position[1] > 0.2  # from -0.1 m
            view.seek(0.2)
            assert "no command yet" in view.command_text.content
            browser.click("Play")
            deadline = time.monotonic() + 20
            while view.time_s < 1.5 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert view.playing and view.time_s >= 1.5  # it plays on its own
            browser.click("Pause")
            time.sleep(0.5)
            paused_at = view.time_s
            time.sleep(0.5)
            assert not view.playing and view.time_s == paused_at
    finally:
        view.close()
    from app.cli import main

    port = _free_port()  # the command serves the same view, says where, and ends after --duration
    assert main(["replay", str(path), "--duration", "1", "--port", str(port)]) == 0
    out = capsys.readouterr().out
    assert f"view: http://127.0.0.1:{port}" in out and " s recorded, mode generate" in out


@pytest.fixture(scope="module")
def live_view():
    from app.live_session import LiveSession, SessionConfig
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.model_process import ModelProcess

    printed = []
    session = LiveSession(ModelProcess(shipped_checkpoint_dir()), SessionConfig(), say=printed.append)
    session.start()
    view = BrowserView(session, port=_free_port())
    view.start()
    browser = HeadlessBrowser(width=960, height=600)  # the page renders WebGL in software: fewer pixels, less CPU
    browser.start()
    try:
        browser.open(view.url)
        browser.wait_for("document.body && document.body.innerText.includes('Egocentric camera')",
                         timeout_s=120, what="the side panel")
        yield session, view, browser, printed
    finally:
        browser.close()
        view.close()
        session.close()


@pytest.mark.slow
@needs_browser
def test_the_page_shows_the_robot_where_it_stands(live_view, tmp_path):
    session, view, browser, _ = live_view
    deadline = time.monotonic() + 60
    while view.updates < 10 and time.monotonic() < deadline:  # the robot's poses have reached the page
        time.sleep(0.2)
    time.sleep(2.0)
    shot = browser.screenshot()  # a screenshot of the WebGL page costs ~20 s of software rendering here
    (tmp_path / "view.png").write_bytes(shot)
    with_robot = _png_pixels(shot)
    view.set_robot_visible(False)
    time.sleep(2.0)
    without = _png_pixels(browser.screenshot())
    view.set_robot_visible(True)
    r, g, b = (with_robot[..., k].astype(int) for k in (2, 1, 0))  # BGR
    ball = (r > 150) & (g < 90) & (b < 90)  # the default room's red football, 1.4 m ahead of the robot
    assert ball.sum() > 20, f"{ball.sum()} pixels of the ball on the page"
    changed = np.abs(with_robot.astype(int) - without.astype(int)).sum(axis=2) > 40  # (H, W)
    rows, cols = np.nonzero(changed)
    assert changed.sum() > 2000, f"only {changed.sum()} pixels belong to the robot"
    h, w = changed.shape
    # where the camera looks: the robot stands in the middle of the 3D view, left of the panel
    assert 0.2 * h < rows.mean() < 0.8 * h and 0.2 * w < cols.mean() < 0.7 * w, (rows.mean(), cols.mean())
    assert view.update_rate_hz() > 1.0
    text = browser.evaluate("document.body.innerText")
    for shown in ("Prompt", "Send", "generate", "mimic", "Stop (hold the pose)", "Reset", "head camera",
                  "real-time factor", "latency"):
        assert shown in text, shown


@pytest.mark.slow
@needs_browser
def test_a_prompt_typed_in_the_page_changes_the_motion(live_view):
    session, view, browser, printed = live_view
    plans = []
    session.engine.plan_listeners.append(plans.append)
    before = session.engine.status().replans
    browser.type_into("Prompt", "raise both hands")
    deadline = time.monotonic() + 10
    while view.prompt_box.value != "raise both hands" and time.monotonic() < deadline:
        time.sleep(0.05)
    browser.click("Send")
    deadline = time.monotonic() + 60
    while not any(p.prompt == "raise both hands" for p in plans) and time.monotonic() < deadline:
        time.sleep(0.1)
    answered = [p for p in plans if p.prompt == "raise both hands"]
    assert answered, f"no plan for the typed prompt; the page said {view.answer.content!r}"
    assert session.engine.status().replans > before
    plan = answered[0]
    wrists_over_head = (plan.joints[:, [20, 21], 2] - plan.joints[:, [15], 2]).max(axis=0)  # (2,) m, at best
    assert (wrists_over_head > -0.15).all(), f"the hands did not go up: wrists {wrists_over_head} m over the head"
    assert any("browser > raise both hands" in line for line in printed)
    browser.click("Stop (hold the pose)")
    deadline = time.monotonic() + 10  # the page's answer is written after the engine holds: wait for both
    while not (session.engine.status().holding and "holding" in view.answer.content) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert session.engine.status().holding, view.answer.content
    view._send("   ")  # an empty box: the page says what to do, nothing is sent
    assert "type a prompt first" in view.answer.content and session.engine.status().holding


# -- only the view's own page gets in (app.origin_guard): a real viser server on loopback, raw sockets

def _request(port: int, host: str, origin: str | None = None, websocket: bool = True,
             timeout_s: float = 10.0) -> tuple[int, bytes, bytes]:
    """Send one HTTP request (a WebSocket upgrade, or a plain GET) with these Host / Origin
    headers to 127.0.0.1:port; (status, response body, the first WebSocket frame's bytes or b"")."""
    import base64
    import socket

    import viser

    lines = ["GET / HTTP/1.1", f"Host: {host}"] + ([f"Origin: {origin}"] if origin is not None else [])
    if websocket:
        lines += ["Upgrade: websocket", "Connection: Upgrade", "Sec-WebSocket-Version: 13",
                  f"Sec-WebSocket-Key: {base64.b64encode(os.urandom(16)).decode()}",
                  f"Sec-WebSocket-Protocol: viser-v{viser.__version__}"]
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        received = b""
        while b"\r\n\r\n" not in received:
            chunk = sock.recv(65536)
            if not chunk:
                break
            received += chunk
        head, _, rest = received.partition(b"\r\n\r\n")
        status = int(head.split(b" ")[1])
        if status == 101:  # viser speaks first: read its first frame (binary, unmasked)
            while len(rest) < 2:
                rest += sock.recv(65536)
            return status, b"", rest
        length = next((int(line.split(b":")[1]) for line in head.split(b"\r\n")
                       if line.lower().startswith(b"content-length:")), None)
        while length is None or len(rest) < length:  # the body, then the server closes
            chunk = sock.recv(65536)
            if not chunk:
                break
            rest += chunk
        return status, rest[:length], rest[length:] if length is not None else b""


@pytest.fixture(scope="module")
def served_page():
    """What BrowserView and ReplayView serve (both through _ServedPage._serve), with a one-box model."""
    import mujoco

    from app.view import _ServedPage

    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><geom type='box' size='.1 .1 .1'/></body></worldbody></mujoco>")
    page = _ServedPage("127.0.0.1", _free_port(), update_hz=30.0)
    page._serve(model)
    try:
        yield page
    finally:
        page.close()


@pytest.mark.parametrize("host, origin", [
    ("evil.example:{P}", "http://evil.example"),  # DNS rebinding: evil.example resolves to 127.0.0.1
    ("127.0.0.1:{P}", "http://evil.example"),  # another site's page opening ws://127.0.0.1:P
    ("127.0.0.1:{P}", "null"),
    ("evil.example:{P}", None),
])
def test_another_sites_websocket_is_refused_before_viser_reads_it(served_page, host, origin, caplog):
    port = served_page.port
    before = served_page.refused_connections
    with caplog.at_level("WARNING", logger="app.origin_guard"):
        status, body, after = _request(port, host.format(P=port), origin and origin.format(P=port))
    assert status == 403 and b"refused by the EgoPriMo view" in body and b"not this view's" in body
    assert after == b""  # no viser message: the server closed after the 403
    assert served_page.refused_connections == before + 1
    refusals = [r for r in caplog.records if "refused a WebSocket" in r.getMessage()]
    assert len(refusals) == 1 and refusals[0].exc_info is None
    assert not served_page.server.get_clients()


@pytest.mark.parametrize("name", ["127.0.0.1", "localhost"])
def test_the_views_own_page_connects_and_viser_speaks(served_page, name):
    port = served_page.port
    before = served_page.refused_connections
    status, _, first = _request(port, f"{name}:{port}", f"http://{name}:{port}")
    assert status == 101
    assert first[0] & 0x0F == 0x2 and not first[1] & 0x80  # a binary frame from the server (unmasked)
    status, _, first = _request(port, f"{name}:{port}", None)  # no Origin (a local script): the Host decides
    assert status == 101 and first
    assert served_page.refused_connections == before


def test_a_page_read_through_a_foreign_host_is_refused(served_page):
    port = served_page.port
    before = served_page.refused_connections
    status, body, _ = _request(port, "evil.example", websocket=False)  # DNS rebinding reads the page
    assert status == 403 and b"Host 'evil.example'" in body
    status, body, _ = _request(port, f"127.0.0.1:{port}", websocket=False)  # viser still serves its page
    assert status == 200 and b"<html" in body.lower()
    assert served_page.refused_connections == before + 1


@needs_browser
def test_the_page_opened_in_a_browser_is_not_refused(served_page):
    before = served_page.refused_connections
    with HeadlessBrowser(width=640, height=400) as browser:
        browser.open(served_page.url)  # http://127.0.0.1:P; the page opens ws://127.0.0.1:P from there
        deadline = time.monotonic() + 60
        while not served_page.server.get_clients() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert served_page.server.get_clients(), f"{served_page.refused_connections - before} refused"
    assert served_page.refused_connections == before
