"""Benchmark the live session on this machine: everything running (sim + QP at 250 Hz,
head camera at 10 fps, the planner and the ego encoder), scripted prompts every few
seconds. Reports medians over the run: prompt-to-motion latency, re-plan latency,
real-time factor, and resident memory growth (this process and the model's).

    python bench/live_session.py --duration 60          # the issue asks for 600 s
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

import numpy as np

PROMPTS = ["wave your right hand", "raise both hands", "squat down", "punch with your right hand", "bow",
           "clap your hands", "stand still"]


def rss_mb(pid: int | str = "self") -> float:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20
    except OSError:
        return 0.0


def total_rss_mb(session) -> float:
    """This process and the model's (the live app's two processes)."""
    child = getattr(session.engine.model, "pid", None)
    return rss_mb() + (rss_mb(child) if child else 0.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds (run in real time)")
    parser.add_argument("--every", type=float, default=5.0, help="a new prompt every this many seconds")
    parser.add_argument("--out", help="write the numbers as JSON here")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.live_session import LiveSession, SessionConfig
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.model_process import ModelProcess

    session = LiveSession(ModelProcess(shipped_checkpoint_dir()), SessionConfig(), say=lambda text: None)
    session.start()
    prompt_latency, rtf, memory = [], [], []
    try:
        session.wait_until(2.0)
        rss0 = total_rss_mb(session)
        next_prompt, k, next_sample = 2.0, 0, 3.0
        while session.clock_s < args.duration and session.running:
            if session.clock_s >= next_prompt:
                plans = session.engine.status().replans
                session.handle(PROMPTS[k % len(PROMPTS)])
                k += 1
                next_prompt += args.every
                plan = session.engine.wait_for_plan(plans, timeout_s=10)
                while plan is not None and plan.task != "gen":  # the plan that answers the prompt
                    plan = session.engine.wait_for_plan(plan.index, timeout_s=10)
                if plan is not None:
                    prompt_latency.append(session.engine.status().prompt_to_motion_s)
            if session.clock_s >= next_sample:
                rtf.append(session.real_time_factor())
                memory.append(total_rss_mb(session) - rss0)
                next_sample += 1.0
            time.sleep(0.01)
        replan_median_s = session.engine.status().median_replan_s
    finally:
        session.close()
    result = {
        "duration_s": args.duration, "prompts": len(prompt_latency),
        "prompt_to_motion_median_ms": 1e3 * float(np.median(prompt_latency)) if prompt_latency else None,
        "replan_median_ms_last_50": 1e3 * replan_median_s,
        "real_time_factor_median": float(np.median(rtf)) if rtf else None,
        "real_time_factor_min": float(np.min(rtf)) if rtf else None,
        "rss_growth_mb_end": memory[-1] if memory else None,
        "rss_growth_mb_max": max(memory) if memory else None,
        "falls": session.tracker.falls, "cpus": os.cpu_count(),
    }
    print(json.dumps(result, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
