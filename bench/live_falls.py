"""Falls of the live robot, reproducibly: the live bench's prompt sequence (a new prompt
every 5 s) through the app's own live session in the empty room (or --room default), without the wall clock
(lockstep: the model runs in this process, each re-plan is waited for), so the same run
falls at the same moments. Prints each fall with the prompt it happened under and the
controller's last message; a reproducer for the controller's work (issue 7).

    python bench/live_falls.py --duration 150        # ~5 min on 2 cores
    python bench/live_falls.py --idle --duration 600 # no input at all: does standing hold?
    python bench/live_falls.py --prompts all         # walks, turns, a side step, a kick among thirteen kinds
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os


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
    parser.add_argument("--step-forward-m", type=float, help="the live steps' longest forward step (LiveConfig's)")
    parser.add_argument("--step-turn-rad", type=float, help="the live steps' largest turn per step")
    parser.add_argument("--walk-max-m", type=float, help="the longest walk the live robot takes at a time")
    parser.add_argument("--seed", type=int, default=0, help="the engine's sampling seed")
    parser.add_argument("--room", choices=("empty", "default"), default="empty",
                        help="the empty room, or the app's default furnished one (table, chair, box, ball)")
    parser.add_argument("--robot-past", action="store_true",
                        help="the engine forecasts from the robot's executed path, not from the plans it gave")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)
    logging.disable(logging.WARNING)  # the controller's per-tick warnings; falls are printed below
    if args.walks:  # each walk the live robot steps, as it starts
        logging.disable(logging.NOTSET)
        logging.basicConfig(level=logging.ERROR, format="%(message)s")
        logging.getLogger("robot.live").setLevel(logging.INFO)
    from app.bench_live import ALL_KINDS_PROMPTS, PROMPTS
    from app.live_session import LiveSession, SessionConfig
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.model_process import InProcessModel, faster_precision
    from engine.scene import Scene
    from engine.streaming import StreamConfig
    from robot.live import LiveConfig
    from robot.world import default_scene

    prompts = {"bench": PROMPTS, "all": ALL_KINDS_PROMPTS}.get(args.prompts)
    if prompts is None:
        prompts = tuple(p.strip() for p in args.prompts.split(";") if p.strip())
        if not prompts:
            parser.error(f"--prompts: no prompt in {args.prompts!r}")
    live = LiveConfig(stepping=not args.planted)
    steps = {name: value for name, value in (("max_step_forward_m", args.step_forward_m),
                                             ("max_turn_rad", args.step_turn_rad)) if value is not None}
    live = dataclasses.replace(live, step_config=dataclasses.replace(live.step_config, **steps),
                               walk_max_m=args.walk_max_m or live.walk_max_m)
    print(f"live steps: {live.step_config.max_step_forward_m} m forward, {live.step_config.max_turn_rad} rad; "
          f"walks of at most {live.walk_max_m} m; the engine forecasts from the "
          f"{'robot' + chr(39) + 's path' if args.robot_past else 'plans'}", flush=True)
    checkpoint = load_checkpoint(shipped_checkpoint_dir())
    session = LiveSession(InProcessModel(checkpoint, bf16=faster_precision(checkpoint).bf16),
                          SessionConfig(lockstep=True, realtime=False, scene=default_scene() if args.room == "default" else Scene(),
                                        live=live, stream=StreamConfig(seed=args.seed),
                                        forecast_from_robot=args.robot_past))
    session.start(threaded=False)
    tracker = session.tracker
    k, next_prompt, prompt, reported = 0, 2.0, session.engine.status().prompt, 0
    try:
        while session.clock_s < args.duration:
            t = session.clock_s
            if t >= next_prompt and not args.idle:
                prompt = prompts[k % len(prompts)]
                if args.walks:
                    print(f"t {t:.1f} s: {prompt!r}", flush=True)
                k += 1
                next_prompt += args.every
                session.handle(prompt)
            session.step_until(t + 0.1)
            for fell, doing in zip(tracker.fall_events[reported:], tracker.fall_doings[reported:]):
                print(f"fall at {session.clock_s:.1f} s under {prompt!r}, {doing}: {fell.reason} (trunk tilt "
                      f"{fell.trunk_tilt_deg:.0f} deg, pelvis {fell.pelvis_height_m:.2f} m)", flush=True)
            reported = len(tracker.fall_events)
    finally:
        session.close()
    stats = tracker.controller.stats
    print(f"{args.duration:g} s: {tracker.falls} falls, {stats.qp_failures} failed QP solves, "
          f"{tracker.speed_limited_ticks} speed-limited ticks of {stats.ticks}, {tracker.walks} walks stepped "
          f"({tracker.chained_walks} stepped on from the last), "
          f"stand-ins {tracker.stand_ins or 'none'}")


if __name__ == "__main__":
    main()
