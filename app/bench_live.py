"""The live app measured with everything running (`egoprimo bench`, section "live";
`python bench/live_session.py`): the simulated G1 under the QP at 250 Hz with its head
camera at 10 fps, the streaming engine, the model in its own process, scripted prompts
every few seconds. Medians over the run: prompt-to-motion latency (a prompt to the plan
that answers it being followed), re-plan latency, real-time factor (over 2 s windows,
sampled every second), and the resident memory growth of both processes (from 2 s in,
after the start-up; and over the second half, which shows whether it levels off).
"""

from __future__ import annotations

import contextlib
import os
import resource
import time

import numpy as np

PROMPTS = ("wave your right hand", "raise both hands", "squat down", "punch with your right hand", "bow",
           "clap your hands", "stand still")
# thirteen kinds, the robot's feet among them: walks, turns, a side step, a kick, a reach (bench/live_falls.py,
# bench/live_session.py --prompts all)
ALL_KINDS_PROMPTS = ("walk forward", "wave your right hand", "turn left", "squat down", "walk backward",
                     "clap your hands", "turn right", "raise both hands", "side step to the left", "bow",
                     "kick the ball", "reach for the table", "stand still")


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


@contextlib.contextmanager
def live_app_session(source: str = "sim"):
    """The live app as `egoprimo run` starts it (the model in its own process), closed on exit."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.live_session import LiveSession, SessionConfig, limit_malloc_arenas
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.model_process import ModelProcess

    limit_malloc_arenas()  # as `egoprimo run` does, before the model's process starts
    session = LiveSession(ModelProcess(shipped_checkpoint_dir()), SessionConfig(), source=source,
                          say=lambda text: None)
    session.start()
    try:
        yield session
    finally:
        session.close()


def bench_live(duration_s: float = 60.0, every_s: float = 5.0, say=print, session=None,
               prompts: tuple[str, ...] = PROMPTS) -> dict[str, float]:
    """Run a scripted live session of `duration_s` simulated seconds (in real time), a prompt
    of `prompts` in turn every `every_s`: a fresh session, or `session` (from
    live_app_session, not yet prompted) left running."""
    if session is None:
        with live_app_session() as session:
            return bench_live(duration_s, every_s, say, session, prompts)
    prompt_latency, rtf, memory, fall_prompts = [], [], [], []
    falls_seen = 0
    session.wait_until(2.0)
    rss0 = total_rss_mb(session)
    next_prompt, k, next_sample = 2.0, 0, 3.0
    prompt = session.engine.status().prompt
    while session.clock_s < duration_s and session.running:
        if session.clock_s >= next_prompt:
            plans = session.engine.status().replans
            prompt = prompts[k % len(prompts)]
            session.handle(prompt)
            k += 1
            next_prompt += every_s
            plan = session.engine.wait_for_plan(plans, timeout_s=10)
            while plan is not None and plan.task != "gen":  # the plan that answers the prompt
                plan = session.engine.wait_for_plan(plan.index, timeout_s=10)
            if plan is not None:
                prompt_latency.append(session.engine.status().prompt_to_motion_s)
        if session.clock_s >= next_sample:
            rtf.append(session.real_time_factor())
            memory.append(total_rss_mb(session) - rss0)
            next_sample += 1.0
        if session.tracker.falls > falls_seen:
            falls_seen = session.tracker.falls
            tracker = session.tracker
            event = tracker.fall_events[-1] if tracker.fall_events else None
            doing = tracker.fall_doings[-1] if tracker.fall_doings else "?"
            fall_prompts.append(f"{session.clock_s:.1f} s, prompt {prompt!r}, {doing}"
                                + (f": {event.reason}" if event is not None else ""))
        time.sleep(0.01)
    status = session.engine.status()
    for line in fall_prompts:
        say(f"  fall at {line}")
    half = len(memory) // 2
    return {
        "live_duration_s": float(duration_s),
        "live_prompts": float(len(prompt_latency)),
        "live_prompt_kinds": float(len(set(prompts[:k]))),
        "live_walks": float(session.tracker.walks),
        "live_chained_walks": float(session.tracker.chained_walks),
        "live_kicks": float(session.tracker.kicks),
        "live_prompt_to_motion_median_ms": 1e3 * float(np.median(prompt_latency)) if prompt_latency else float("nan"),
        "live_prompt_to_motion_max_ms": 1e3 * float(np.max(prompt_latency)) if prompt_latency else float("nan"),
        "live_replan_median_ms_last_50": 1e3 * status.median_replan_s,
        "live_real_time_factor_median": float(np.median(rtf)) if rtf else float("nan"),
        "live_real_time_factor_min": float(np.min(rtf)) if rtf else float("nan"),
        "live_rss_growth_mb": memory[-1] if memory else float("nan"),
        "live_rss_growth_second_half_mb": memory[-1] - memory[half] if len(memory) > 2 else float("nan"),
        "live_replans_cancelled": float(status.cancelled),
        "live_engine_errors": float(status.errors),
        "live_falls": float(session.tracker.falls),
    }
