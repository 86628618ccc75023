"""`egoprimo replay` and `egoprimo export`: what a recorded session holds, played back or converted.

replay shows the recording in the browser view (app.view.ReplayView): the recorded robot,
scene objects (/scene) and SMPL body on a timeline to scrub and play, with the head
camera's frames and the commands of the time, until Ctrl-C. `replay --headless`
re-simulates the recorded SMPL motion instead, on a fresh simulated G1 in the recorded
world (its objects where they started; the empty room for a recording without a scene),
with the same online retargeting and whole-body QP as the live run, not the model,
printing the recorded commands at their times and, at the end, how well the robot followed
and whether it fell. A recording cut short (a killed run) plays up to its last complete
message.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from app.recording import RecordingError, read_recording


def _recorded_reference(times: np.ndarray, joints: np.ndarray):
    """joints_at(t_s) over the recorded frames (held at both ends, linear between)."""
    def joints_at(t_s: float) -> np.ndarray:
        k = int(np.clip(np.searchsorted(times, t_s) - 1, 0, len(times) - 1))
        if k + 1 >= len(times) or t_s <= times[0]:
            return joints[k]
        a = float(np.clip((t_s - times[k]) / max(times[k + 1] - times[k], 1e-9), 0.0, 1.0))
        return (1 - a) * joints[k] + a * joints[k + 1]

    return joints_at


def replay_command(path: Path, headless: bool = True, realtime: bool = True, port: int = 8080,
                   duration_s: float | None = None) -> int:
    recording = read_recording(path)
    times, joints = recording.followed_joints()
    info = recording.topic("/session")[0][1]
    world = recording.scene()
    scene = "no scene (an empty room)" if world is None else f"{len(world.objects)} scene objects"
    print(f"{path}: {recording.duration_s:.2f} s recorded, mode {info.get('mode')}, source {info.get('source')}, "
          f"{len(times)} motion frames, {len(recording.topic('/ego/image'))} ego frames, {scene}"
          + ("" if recording.complete else f"; {recording.problem}"))
    if not headless:
        return _replay_in_browser(recording, port, duration_s)
    return _resimulate(recording, times, joints, realtime)


def _replay_in_browser(recording, port: int, duration_s: float | None) -> int:
    from app.view import ReplayView

    view = ReplayView(recording, port=port)
    view.start()
    print(f"view: {view.url} (a timeline of the recording: drag the time slider, or Play); Ctrl-C ends", flush=True)
    view.play()
    try:
        time.sleep(duration_s) if duration_s is not None else threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
    return 0


def _resimulate(recording, times: np.ndarray, joints: np.ndarray, realtime: bool) -> int:
    from robot.live import LiveTracker
    from robot.sim import SimulatedG1

    commands = list(recording.topic("/command"))
    reference = _recorded_reference(times, joints)
    sim = SimulatedG1(recording.scene(), realtime=realtime)  # an old recording (no scene): the empty room
    tracker = None
    try:
        tracker = LiveTracker(sim)
        tracker.clock_offset_s = float(times[0])
        tracker.reset(reference)
        joint_errors, started = [], time.perf_counter()
        while tracker.clock_s <= times[-1]:
            t = tracker.clock_s
            while commands and commands[0][0] <= t:
                when, c = commands.pop(0)
                print(f"[{when:6.2f} s] > {c['line']}\n           {c['answer']}")
            report = tracker.tick(reference)
            if report.fell is not None:
                print(f"[{t:6.2f} s] fall ({report.fell.reason}); the robot restarts standing")
                tracker.reset(reference)
            joint_errors.append(float(np.mean(np.abs(sim.observe().joint_pos_rad - report.q_ref_rad))))
        wall = time.perf_counter() - started
    finally:
        if tracker is not None:
            tracker.close()
        sim.close()
    print(f"replayed {times[-1] - times[0]:.2f} s: falls {tracker.falls}, real-time factor "
          f"{(times[-1] - times[0]) / wall:.2f}, joint tracking error (vs the retargeted reference) median "
          f"{np.degrees(np.median(joint_errors)):.1f} deg")
    print(f"falls: {tracker.falls}")
    return 0


def export_command(path: Path, bvh: Path | None, csv: Path | None) -> int:
    from engine.data.export import write_bvh
    from robot.robot_csv import RobotMotion, write_robot_csv

    if bvh is None and csv is None:
        raise RecordingError("egoprimo export: say what to write: --bvh F.bvh and/or --csv F.csv")
    recording = read_recording(path)
    if not recording.complete:
        print(f"{path}: {recording.problem}; exporting what it holds")
    if bvh is not None:
        times, pose, trans = recording.smpl_motion()
        fps = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 30.0
        written = write_bvh(pose, trans, round(fps), bvh)
        print(f"wrote {written} ({len(times)} frames of SMPL motion at {round(fps)} fps)")
    if csv is not None:
        times, base_pos, base_quat, joint_pos = recording.robot_joint_positions()
        fps = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 30.0
        contacts = np.array([p.get("foot_contact", [True, True]) for _, p in recording.topic("/robot/state")], bool)
        motion = RobotMotion(fps=float(round(fps)), root_pos=base_pos, root_quat_wxyz=base_quat, joint_pos=joint_pos,
                             contacts=contacts)
        for written in write_robot_csv(motion, csv):
            print(f"wrote {written}")
    return 0
