"""Falls of the live robot, reproducibly: the live bench's prompt sequence (a new prompt
every 5 s) through the streaming engine and the live tracker, without the wall clock
(the model runs in this process, each re-plan is waited for), so the same run falls at
the same moments. Prints each fall with the prompt it happened under and the
controller's last message; a reproducer for the controller's work (issue 7).

    python bench/live_falls.py --duration 150        # ~5 min on 2 cores
    python bench/live_falls.py --idle --duration 600 # no input at all: does standing hold?
    python bench/live_falls.py --prompts all         # walks, turns, a side step, a kick among thirteen kinds
"""

from __future__ import annotations

import argparse
import logging
import os


ALL_PROMPTS = ("walk forward", "wave your right hand", "turn left", "squat down", "walk backward", "clap your hands",
               "turn right", "raise both hands", "side step to the left", "bow", "kick the ball",
               "reach for the table", "stand still")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=150.0, help="simulated seconds")
    parser.add_argument("--every", type=float, default=5.0, help="a new prompt every this many seconds")
    parser.add_argument("--idle", action="store_true", help="no prompts: the idle prompt's forecasts only")
    parser.add_argument("--planted", action="store_true", help="the live robot's feet planted (no live stepping)")
    parser.add_argument("--walks", action="store_true", help="print each walk the robot steps (and its warnings)")
    parser.add_argument("--prompts", default="bench",
                        help="bench: the live bench's seven (gestures, squat, bow, stand still); all: thirteen kinds, "
                             "walks, turns, a side step and a kick among them; or prompts of your own, separated by "
                             "';' (say 'jump;run forward;lie down on the floor')")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)
    logging.disable(logging.WARNING)  # the controller's per-tick warnings; falls are printed below
    if args.walks:  # each walk the live robot steps, as it starts
        logging.disable(logging.NOTSET)
        logging.basicConfig(level=logging.ERROR, format="%(message)s")
        logging.getLogger("robot.live").setLevel(logging.INFO)
    from app.bench_live import PROMPTS
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.model_process import InProcessModel, faster_precision
    from engine.streaming import StreamConfig, StreamingEngine
    from robot.live import LiveConfig, LiveTracker
    from robot.sim import SimulatedG1

    prompts = {"bench": PROMPTS, "all": ALL_PROMPTS}.get(args.prompts)
    if prompts is None:
        prompts = tuple(p.strip() for p in args.prompts.split(";") if p.strip())
        if not prompts:
            parser.error(f"--prompts: no prompt in {args.prompts!r}")
    checkpoint = load_checkpoint(shipped_checkpoint_dir())
    engine = StreamingEngine(InProcessModel(checkpoint, bf16=faster_precision(checkpoint).bf16), StreamConfig())
    engine.start(0.0)
    sim = SimulatedG1(realtime=False)
    tracker = LiveTracker(sim, config=LiveConfig(stepping=not args.planted))
    tracker.reset(engine.joints_at)
    k, next_prompt, prompt = 0, 2.0, engine.status().prompt
    try:
        while tracker.clock_s < args.duration:
            t = tracker.clock_s
            before = engine.status().replans
            engine.advance(t)
            if t >= next_prompt and not args.idle:
                prompt = prompts[k % len(prompts)]
                if args.walks:
                    print(f"t {t:.1f} s: {prompt!r}", flush=True)
                k += 1
                next_prompt += args.every
                engine.prompt(prompt)
                engine.advance(t)
                engine.wait_for_plan(before, 30)
            elif engine.replan_due:
                engine.wait_for_plan(before, 30)
            report = tracker.tick(engine.joints_at)
            if report.fell is not None:
                fell = report.fell
                print(f"fall at {t:.1f} s under {prompt!r}: {fell.reason} (trunk tilt {fell.trunk_tilt_deg:.0f} deg, "
                      f"pelvis {fell.pelvis_height_m:.2f} m{', stepping' if tracker.stepping else ''})", flush=True)
                tracker.reset(engine.joints_at)
    finally:
        engine.close()
        tracker.close()
        sim.close()
    stats = tracker.controller.stats
    print(f"{args.duration:g} s: {tracker.falls} falls, {stats.qp_failures} failed QP solves, "
          f"{tracker.speed_limited_ticks} speed-limited ticks of {stats.ticks}, {tracker.walks} walks stepped")


if __name__ == "__main__":
    main()
