"""`egoprimo bench`: throughput of the motion core, the model, the synthetic world, the
encoders, the robot, and the live app with everything running (app/bench_live.py).

Every figure is the median over repeats measured in one run; the machine's
cores and torch's thread count are printed with them.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch


def median_seconds(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def bench_motion(repeats: int) -> dict[str, float]:
    """Frames per second of forward kinematics and of the feature conversions."""
    from engine import motion
    from engine import rotations as rot
    from engine import skeleton as sk

    rng = np.random.default_rng(0)
    n = 240
    pose, trans = sk.rest_pose_upright(n)
    pose = pose + rng.normal(0, 0.2, pose.shape)
    rotmats = rot.axis_angle_to_matrix(pose)
    feats = motion.motion_to_features(pose, trans, 30.0)
    batch = 64
    rot_t = torch.as_tensor(np.repeat(rotmats[None], batch, 0), dtype=torch.float32)
    trans_t = torch.as_tensor(np.repeat(trans[None], batch, 0), dtype=torch.float32)
    feats_t = torch.as_tensor(np.repeat(feats.features[None], batch, 0))
    results = {
        "fk_numpy_240_frames_per_s": n / median_seconds(lambda: sk.forward_kinematics(rotmats, trans), repeats),
        "fk_torch_64x240_frames_per_s": batch * n / median_seconds(
            lambda: sk.forward_kinematics(rot_t, trans_t), repeats),
        "motion_to_features_frames_per_s": n / median_seconds(
            lambda: motion.motion_to_features(pose, trans, 30.0), repeats),
        "features_to_motion_frames_per_s": n / median_seconds(
            lambda: motion.features_to_motion(feats.features, feats.T_world_canon), repeats),
        "features_to_joints_fk_torch_64x240_frames_per_s": batch * n / median_seconds(
            lambda: motion.joints_from_feature_rotations(feats_t), repeats),
    }
    return results


def bench_synth(repeats: int) -> dict[str, float]:
    """Clips per minute of the synthetic world on one core (full clips: composed motion
    plus 80 rendered 128x128 egocentric frames), and the composition alone."""
    from engine.synth.world import SynthConfig, synthesize_clip

    n = max(2, repeats // 2)
    full = median_seconds(lambda: [synthesize_clip(0, i, SynthConfig(), streams="full") for i in range(n)], 1, warmup=0)
    text = median_seconds(lambda: [synthesize_clip(0, i, SynthConfig(), streams="text") for i in range(n)], 1, warmup=0)
    return {"synth_full_clips_per_min_1_worker": 60 * n / full, "synth_motion_only_clips_per_min_1_worker": 60 * n / text}


def bench_model(repeats: int) -> dict[str, float]:
    """The `small` preset on this CPU (untrained weights: latency does not depend on
    training): forward latency and the time to sample 8 s of motion at 50, 10 and 4
    Euler steps and 4 Heun steps (batch 1, every stream hidden but the text slot),
    and each preset's parameter count."""
    from engine.flow import sample_euler, sample_heun
    from engine.model import PRESETS, Conditions, TripleStreamDiT, parameter_count

    config = PRESETS["small"]
    model = TripleStreamDiT(config).eval()
    cond = Conditions.hidden(config, batch=1, text_len=16)
    x = torch.randn(1, config.t_max, config.motion_dim)
    tau = torch.zeros(1)

    def velocity(x_tau, t):
        return model(x_tau, t, cond)

    results = {f"params_{name}": float(parameter_count(c)) for name, c in PRESETS.items()}
    samples, warmup = max(1, repeats // 5), int(repeats >= 15)  # --quick: one sample each, warmed by the forwards
    with torch.no_grad():
        results["small_forward_ms"] = 1e3 * median_seconds(lambda: velocity(x, tau), repeats)
        for steps in (50, 10, 4):
            results[f"small_euler{steps}_8s_ms"] = 1e3 * median_seconds(
                lambda: sample_euler(velocity, x, steps), samples, warmup)
        results["small_heun4_8s_ms"] = 1e3 * median_seconds(lambda: sample_heun(velocity, x, 4), samples, warmup)
    return results


def bench_robot(repeats: int) -> dict[str, float]:
    """SMPL -> G1 retargeting with placo on this machine (one thread: placo does not
    parallelise): offline frames/s over an 8 s synthetic clip (walk, wave, squat), and
    the online step's median latency per frame (warm-started, as the app runs it).
    GMR, the public reference, claims 35-70 frames/s."""
    from engine import skeleton as sk
    from engine.synth.world import synthesize_clip
    from robot.retarget import Retargeter

    clip = synthesize_clip(0, 1, skills=("walk_forward", "wave", "squat"), streams="text").clip
    joints = sk.joints_from_pose(clip.pose_aa.astype(np.float64), clip.trans.astype(np.float64))
    retargeter = Retargeter(fps=clip.fps)
    offline_s = median_seconds(lambda: retargeter.retarget_clip(joints, clip.fps), max(1, repeats // 5))
    contacts = [(True, True)] * len(joints)
    retargeter.reset(joints[0])
    step_s = []
    for t in range(1, len(joints)):
        start = time.perf_counter()
        retargeter.step(joints[t], contacts[t], frame_index=t)
        step_s.append(time.perf_counter() - start)
    return {"retarget_offline_frames_per_s": len(joints) / offline_s,
            "retarget_online_step_median_ms": 1e3 * statistics.median(step_s),
            "retarget_online_step_p95_ms": 1e3 * float(np.percentile(step_s, 95))}


def bench_control(repeats: int) -> dict[str, float]:
    """The whole-body controller closing the loop on the simulated G1 (robot/control.py:
    placo dynamics QP at 250 Hz, physics at 500 Hz) while the head camera renders its
    128x128 view at 10 fps, as the app will: the QP's median solve time and the closed
    loop's real-time factor (simulated s per wall s), standing for 2 s (quick) or 5 s."""
    from robot.control import WholeBodyController
    from robot.reference import stand_motion
    from robot.tracking import track
    from robot.sim import SimulatedG1

    duration_s = 2.0 if repeats < 15 else 5.0
    sim = SimulatedG1(realtime=False)
    rendered = []

    def render_at_10_fps(s: SimulatedG1, t_s: float) -> None:
        if t_s * 10.0 >= len(rendered) - 1e-9:
            rendered.append(s.render_head_camera(128, 128))

    try:
        result = track(sim, stand_motion(sim, duration_s), WholeBodyController(), on_tick=render_at_10_fps)
    finally:
        sim.close()
    return {"control_solve_median_ms": result.solve_time_median_ms,
            "control_closed_loop_real_time_factor_with_head_camera_10fps": result.real_time_factor,
            "control_falls": float(result.falls)}


def bench_encoders(repeats: int) -> dict[str, float]:
    from engine.encoders.bench import benchmark_encoders

    return benchmark_encoders(repeats=repeats)


def bench_quality_vs_steps(repeats: int) -> dict[str, float]:
    from app.bench_quality import QUICK_SETTINGS, bench_quality
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.errors import CheckpointError

    try:
        shipped_checkpoint_dir()
    except CheckpointError as exc:
        print(f"  skipped: {exc}")
        return {}
    if repeats < 15:  # --quick: one clip, the evaluation sampler and the interactive ones (with their references)
        return bench_quality(n_clips=1, settings=QUICK_SETTINGS)
    return bench_quality(n_clips=12)


def bench_live_session(repeats: int, duration_s: float | None = None, session=None) -> dict[str, float]:
    """The live app with everything running, a prompt every 5 s of thirteen kinds (walks, turns, a
    side step and a kick among them: the robot steps)."""
    from app.bench_live import ALL_KINDS_PROMPTS, bench_live

    return bench_live(duration_s or (10.0 if repeats < 15 else 60.0), session=session, prompts=ALL_KINDS_PROMPTS)


def bench_remote_session(repeats: int, session=None) -> dict[str, float]:
    from app.bench_remote import bench_remote

    return bench_remote(10.0 if repeats < 15 else 60.0, session=session)


SECTIONS = ("motion", "model", "synth", "encoders", "robot", "control", "quality", "live", "remote")


def run_benchmarks(quick: bool = False, out: Path | None = None, only: tuple[str, ...] = (),
                   live_duration_s: float | None = None) -> int:
    unknown = [name for name in only if name not in SECTIONS]
    if unknown:
        from engine.errors import EgoPriMoError

        raise EgoPriMoError(f"--only {','.join(unknown)}: the sections are {', '.join(SECTIONS)}")
    repeats = 3 if quick else 15
    header = {
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "repeats": repeats,
    }
    print("egoprimo bench: " + ", ".join(f"{k} {v}" for k, v in header.items()))
    results: dict[str, float] = {}
    with contextlib.ExitStack() as stack:
        shared: list = []

        def live_session():
            """--quick: the live and remote sections share one live session (its start-up is ~10 s);
            otherwise each starts its own, so that neither measures the other's leftovers."""
            if not quick:
                return None
            if not shared:
                from app.bench_live import live_app_session

                shared.append(stack.enter_context(live_app_session()))
            return shared[0]

        sections = (("motion", bench_motion), ("model", bench_model), ("synth", bench_synth),
                    ("encoders", bench_encoders), ("robot", bench_robot), ("control", bench_control),
                    ("quality", bench_quality_vs_steps),
                    ("live", lambda r: bench_live_session(r, live_duration_s, live_session())),
                    ("remote", lambda r: bench_remote_session(r, live_session())))
        for name, bench in sections:
            if only and name not in only:
                continue
            print(f"[{name}]", flush=True)
            started = time.perf_counter()
            for key, value in bench(repeats).items():
                results[key] = value
                print(f"  {key:50s} {value:12.3f}" if abs(value) < 10 else f"  {key:50s} {value:12.1f}", flush=True)
            print(f"  ({name}: {time.perf_counter() - started:.1f} s)", flush=True)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"header": header, "results": results}, indent=1))
        print(f"results: {out}")
    return 0
