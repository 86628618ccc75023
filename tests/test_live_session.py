"""The live app end to end: the REPL (prompt-toolkit pipe input) steering the simulated G1,
/stop, scripted runs, recordings killed with SIGKILL and replayed. Real model, real MuJoCo,
real placo, real files."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from app.live_session import LiveSession, SessionConfig
from app.recording import SessionRecorder, read_recording, RecordingError
from app.run_command import ScriptError, parse_script
from engine.checkpoint import shipped_checkpoint_dir
from engine.model_process import ModelProcess

os.environ.setdefault("MUJOCO_GL", "egl")


def _right_wrist_z(session):
    return float(session.tracker.controller.robot.get_T_world_frame("right_wrist_yaw_link")[2, 3])


@pytest.mark.slow
def test_repl_prompts_move_the_robot_and_stop_holds(tmp_path):
    from prompt_toolkit.input import create_pipe_input
    from prompt_toolkit.output import DummyOutput

    from app.repl import run_repl

    printed = []
    session = LiveSession(ModelProcess(shipped_checkpoint_dir()), SessionConfig(), say=printed.append)
    session.start()
    try:
        with create_pipe_input() as pipe:
            repl = threading.Thread(target=run_repl, args=(session, tmp_path / "history", pipe, DummyOutput(),
                                                           printed.append), daemon=True)
            repl.start()
            assert session.wait_until(1.0, timeout_s=60)
            rest_z = _right_wrist_z(session)
            pipe.send_text("\r")  # an empty line gets a one-line answer
            pipe.send_text("/nonsense\r")
            pipe.send_text("wave your right hand\r")
            wrist = []
            t_end = session.clock_s + 4.0
            while session.clock_s < t_end:
                wrist.append(_right_wrist_z(session))
                time.sleep(0.02)
            assert max(wrist) > rest_z + 0.15, f"the right wrist rose only {max(wrist) - rest_z:.3f} m"
            pipe.send_text("/stop\r")
            t_stop = session.clock_s
            assert session.wait_until(t_stop + 2.0, timeout_s=30)  # the blend, and the robot settling on it
            q0, ref0 = session.sim.observe().joint_pos_rad.copy(), session.engine.joints_at(session.clock_s)
            assert session.wait_until(t_stop + 3.0, timeout_s=30)
            q1, ref1 = session.sim.observe().joint_pos_rad, session.engine.joints_at(session.clock_s)
            assert np.array_equal(ref0, ref1)  # the reference is held exactly
            # the arms and the waist hold it; the legs still work for balance (a hip yaw was seen to drift
            # 0.15 rad in that second: the controller's, not the hold's, see issue 7)
            moved = np.abs(q1 - q0)[12:]
            assert moved.max() < 0.1, f"joint {12 + moved.argmax()} moved {moved.max():.3f} rad in 1 s while holding"
            assert session.engine.status().holding
            pipe.send_text("/status\r")
            pipe.send_text("/quit\r")
            repl.join(timeout=30)
            assert not repl.is_alive()
        text = "\n".join(printed)
        assert "(empty line: type a prompt" in text
        assert "unknown command '/nonsense'; /help lists the commands" in text
        assert "prompt: 'wave your right hand' (re-planning now)" in text
        assert "holding the pose" in text and "mode generate | prompt 'wave your right hand' (holding)" in text
        assert session.tracker.falls == 0
    finally:
        session.close()


@pytest.mark.slow
def test_egoprimo_with_no_arguments_starts_the_view_and_prints_its_url():
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    out = subprocess.run([sys.executable, "-m", "app"], stdin=subprocess.DEVNULL, capture_output=True, text=True,
                         env=env, timeout=180)  # stdin at its end: the session starts, then ends
    assert out.returncode == 0, out.stdout + out.stderr
    assert "view: http://127.0.0.1:" in out.stdout and "zenoh: prompts on egoprimo/g1/prompt" in out.stdout
    assert "ran " in out.stdout  # the summary


@pytest.mark.slow
def test_a_recording_killed_with_sigkill_replays_up_to_its_last_second(tmp_path):
    script = tmp_path / "prompts.txt"
    script.write_text("# raise, then stop\n0.5 raise both hands\n3 /stop\n")
    record = tmp_path / "killed.mcap"
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "app", "run", "--headless", "--script", str(script),
                             "--duration", "60", "--record", str(record)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    seen = []
    try:
        for line in proc.stdout:
            seen.append(line)
            if line.startswith("[  5."):  # 5 s of session clock
                break
        assert proc.poll() is None, "".join(seen)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    recording = read_recording(record)
    assert recording.duration_s >= 4.0, (recording.duration_s, recording.problem)
    with open(record, "rb") as f:  # the standard seeking reader (what Foxglove and other tools use) reads it too
        smpl_ns = [m.log_time for _, c, m in make_reader(f).iter_messages() if c.topic == "/motion/smpl"]
    assert smpl_ns and abs(smpl_ns[-1] / 1e9 - recording.topic("/motion/smpl")[-1][0]) < 1.0
    lines = [c["line"] for _, c in recording.topic("/command")]
    assert lines == ["raise both hands", "/stop"]
    times, joints = recording.followed_joints()
    assert joints.shape[1:] == (24, 3) and times[-1] >= 4.0
    replay = subprocess.run([sys.executable, "-m", "app", "replay", str(record), "--headless", "--fast"],
                            capture_output=True, text=True, env=env, timeout=300)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert "> raise both hands" in replay.stdout and "falls: 0" in replay.stdout
    bvh, csv = tmp_path / "s.bvh", tmp_path / "s.csv"
    export = subprocess.run([sys.executable, "-m", "app", "export", str(record), "--bvh", str(bvh), "--csv", str(csv)],
                            capture_output=True, text=True, env=env, timeout=120)
    assert export.returncode == 0, export.stdout + export.stderr
    assert bvh.read_text().startswith("HIERARCHY") and len(csv.read_text().splitlines()) == len(
        recording.topic("/robot/state"))


def test_recorder_round_trip_and_a_truncated_file(tmp_path):
    path = tmp_path / "s.mcap"
    recorder = SessionRecorder(path, flush_every_s=0.0)
    rng = np.random.default_rng(0)
    for k in range(20):
        t = k / 30
        recorder.motion(t, rng.normal(size=(24, 3)), rng.normal(size=3), rng.normal(size=(24, 3)))
    recorder.command(0.1, "wave", "prompt: 'wave'", True)
    recorder.ego_frame(0.1, rng.integers(0, 255, (32, 32, 3), dtype=np.uint8), np.array([0, 0, 1.5, 1, 0, 0, 0.0]))
    size_before_close = path.stat().st_size
    recorder.close()
    full = read_recording(path)
    assert full.complete and len(full.topic("/motion/smpl")) == 20
    with open(path, "rb") as f:  # the standard seeking reader, with the summary close() wrote
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == recorder.messages == 24  # /session, 20 motion, command, image, pose
        assert len(list(reader.iter_messages())) == 24
    times, pose, trans = full.smpl_motion()
    assert pose.shape == (20, 24, 3) and np.allclose(times, np.arange(20) / 30, atol=1e-9)
    assert full.topic("/ego/image")[0][1]["format"] == "jpeg"
    cut = tmp_path / "cut.mcap"
    tail_bytes = 13 + 29 + 8  # DataEnd, Footer, magic: the open tail the file ends in before close()
    cut.write_bytes(path.read_bytes()[: size_before_close - tail_bytes - 7])  # no tail, a message cut short
    partial = read_recording(cut)
    assert not partial.complete and "ends mid-record" in partial.problem
    assert len(partial.topic("/motion/smpl")) == 20
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(RecordingError, match="not a readable MCAP recording"):
        read_recording(tmp_path / "junk.mcap")
    with pytest.raises(RecordingError, match="a recording is an .mcap file"):
        SessionRecorder(tmp_path / "x.txt")


def test_a_session_records_its_scene_and_reset_puts_the_objects_back(tmp_path):
    import json

    import mujoco

    from engine.checkpoint import load_checkpoint
    from engine.model_process import InProcessModel
    from robot.world import default_scene

    path = tmp_path / "scene.mcap"
    printed = []
    session = LiveSession(InProcessModel(load_checkpoint(shipped_checkpoint_dir())), SessionConfig(lockstep=True),
                          say=printed.append)
    try:
        assert session.sim.scene == default_scene()  # the furnished room unless told otherwise
        session.start(threaded=False)
        session.start_recording(path)
        sim = session.sim
        joint = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_JOINT, "obj3_ball_free")
        start = sim.object_poses()["obj3_ball"].copy()
        sim.data.qvel[sim.model.jnt_dofadr[joint]] = 1.5  # kicked ahead
        session.step_until(1.0)
        rolled = sim.object_poses()["obj3_ball"]
        assert rolled[0] > start[0] + 0.5
        assert session.handle("/reset").ok
        session.step_until(1.1)
        back = sim.object_poses()["obj3_ball"]
        np.testing.assert_allclose(back[:2], start[:2], atol=1e-3)  # where it started (settled on the floor)
        assert "reset: standing, idle prompt" in printed
        session.stop_recording()
    finally:
        session.close()
    with open(path, "rb") as f:  # the standard reader: the description once, the poses at 30 Hz
        messages = [(c.topic, m.log_time / 1e9, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages()
                    if c.topic.startswith("/scene")]
    described = [payload for topic, _, payload in messages if topic == "/scene/description"]
    poses = [(t, payload) for topic, t, payload in messages if topic == "/scene"]
    assert len(described) == 1 and [o["kind"] for o in described[0]["objects"]] == ["table", "chair", "box", "ball"]
    assert 30 <= len(poses) <= 36 and set(poses[0][1]["objects"]) == {"obj0_table", "obj1_chair", "obj2_box",
                                                                      "obj3_ball"}
    assert np.diff([t for t, _ in poses]).max() < 0.04
    ball_x = np.array([p["objects"]["obj3_ball"][0] for _, p in poses])
    assert ball_x[0] == pytest.approx(start[0], abs=0.01) and ball_x.max() > start[0] + 0.5
    assert ball_x[-1] == pytest.approx(start[0], abs=0.01)  # after /reset
    recording = read_recording(path)
    world = recording.scene()  # what replay rebuilds the room from
    assert world.objects == default_scene().objects and world.free == (False, False, True, True)
    times, names, array = recording.object_poses()
    assert array.shape == (len(poses), 4, 7) and names[3] == "obj3_ball"


_KILLED_WRITER = """
import os, signal, sys, time
import numpy as np
from app.recording import SessionRecorder
recorder = SessionRecorder(sys.argv[1], flush_every_s=0.5)
start, k = time.monotonic(), 0
while (t := time.monotonic() - start) < 1.5:
    recorder.motion(t, np.zeros((24, 3)), np.zeros(3), np.zeros((24, 3)))
    k += 1
    time.sleep(0.01)
print(k, t, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_recorder_killed_with_sigkill_leaves_a_file_the_seeking_reader_reads(tmp_path):
    path = tmp_path / "killed.mcap"
    child = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(path)], capture_output=True, text=True,
                           timeout=60, cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert child.returncode == -signal.SIGKILL, child.stderr
    written, last_written_s = int(child.stdout.split()[0]), float(child.stdout.split()[1])
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is None  # never closed: no summary, read linearly
        motion = [m for _, c, m in reader.iter_messages() if c.topic == "/motion/smpl"]
    assert written > 50 and 0 < len(motion) <= written
    assert last_written_s - 1.0 < motion[-1].log_time / 1e9 <= last_written_s
    recording = read_recording(path)
    assert not recording.complete and "not closed" in recording.problem
    assert [round(t * 1e9) for t, _ in recording.topic("/motion/smpl")] == [m.log_time for m in motion]


def test_script_lines_times_and_errors(tmp_path):
    path = tmp_path / "s.txt"
    path.write_text("# comment\n1 wave your right hand\nsquat down\n10.5 /stop\n\n")
    lines = parse_script(path)
    assert [(x.time_s, x.text) for x in lines] == [(1.0, "wave your right hand"), (5.0, "squat down"), (10.5, "/stop")]
    path.write_text("[2] wave\n[6.5] bow\n9s clap your hands\n")
    assert [(x.time_s, x.text) for x in parse_script(path)] == [(2.0, "wave"), (6.5, "bow"), (9.0, "clap your hands")]
    path.write_text("5 wave\n2 squat\n")
    with pytest.raises(ScriptError, match=r"s.txt:2: time 2 s comes before the previous line's 5 s"):
        parse_script(path)
    path.write_text("# nothing\n")
    with pytest.raises(ScriptError, match="holds no prompts or commands"):
        parse_script(path)


def test_run_refuses_a_bad_source_before_loading_the_model(capsys, tmp_path):
    from app.cli import main

    assert main(["run", "--headless", "--source", f"video:{tmp_path / 'x.mp4'}", "--duration", "1"]) == 1
    assert "no file at" in capsys.readouterr().err
    assert main(["run", "--headless", "--source", "camera", "--duration", "1"]) == 1
    assert "unknown source 'camera'" in capsys.readouterr().err
    assert main(["run", "--headless", "--mode", "mimic", "--duration", "1"]) == 1
    assert "mimic follows a wearer's egocentric stream" in capsys.readouterr().err


def test_run_refuses_a_missing_or_malformed_zenoh_config_before_loading_the_model(capsys, tmp_path):
    from app.cli import main

    assert main(["run", "--headless", "--zenoh-config", "/nonexistent.json5", "--duration", "1"]) == 1
    assert "--zenoh-config /nonexistent.json5: no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "peer", listen: { endpoints: [ "tcp/127.0.0.1:7500" ] ')  # cut short
    assert main(["run", "--headless", "--zenoh-config", str(bad), "--duration", "1"]) == 1
    assert f"--zenoh-config {bad} is not a Zenoh configuration" in capsys.readouterr().err


@pytest.mark.slow
def test_a_video_source_feeds_the_engine_and_mimic_follows_it(tmp_path):
    import cv2

    path = tmp_path / "room.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (160, 120))
    for k in range(90):
        frame = np.full((120, 160, 3), 80, np.uint8)
        frame[40:80, k:k + 30] = (0, 180, 255)
        writer.write(frame)
    writer.release()
    printed = []
    session = LiveSession(ModelProcess(shipped_checkpoint_dir()), SessionConfig(), source=f"video:{path}",
                          say=printed.append)
    plans = []
    session.engine.plan_listeners.append(plans.append)
    session.start()
    try:
        assert session.wait_until(2.5, timeout_s=60)
        answer = session.handle("/source")
        assert answer.ok and "no head poses (masked)" in answer.text
        assert session.feeder.frames_pushed >= 20  # 10 fps on the session clock
        times, feats = session.engine.ego.frames_between(0.0, session.clock_s)
        assert len(times) >= 15 and feats.shape[1] == 1280
        assert session.handle("/mode mimic").ok
        assert session.wait_until(session.clock_s + 4.0, timeout_s=60)
        assert "mimic" in {p.task for p in plans}  # reconstructed from the video alone (head cue masked)
        assert session.engine.status().errors == 0, session.engine.status().last_error
        assert any("reached its end; looping" in line for line in printed)
    finally:
        session.close()


def test_the_plans_go_on_from_where_the_robot_walked_not_where_the_plan_did():
    """"walk forward" for 5 s: the plan walks ~0.45 m/s, the robot at its own pace; the engine's
    executed past is the robot's path (SessionConfig.forecast_from_robot), so the plan's body
    stays near the robot instead of 2 m ahead of it (it starts each forecast from the robot)."""
    import math

    from engine.checkpoint import load_checkpoint
    from engine.model_process import InProcessModel
    from engine.motion import body_root
    from engine.scene import Scene

    session = LiveSession(InProcessModel(load_checkpoint(shipped_checkpoint_dir())),
                          SessionConfig(lockstep=True, scene=Scene(), forecast_from_robot=True))
    try:
        session.start(threaded=False)
        assert session.handle("walk forward").ok
        session.step_until(5.0)
        robot = session.robot_in_engine_world()
        body = body_root(*session.engine.pose_at(session.clock_s))
        status = session.engine.status()
    finally:
        session.close()
    assert status.replans >= 4 and session.tracker.falls == 0
    gap = math.hypot(body[0] - robot[0], body[1] - robot[1])
    assert gap < 0.8, f"the plan's body is {gap:.2f} m from the robot"
