"""A flood of prompts over Zenoh, and how soon the last one is executed after it ends.

A second process sends prompts to a live session (the shipped model, the simulated G1,
the bridge on a loopback port) at --rate a second for --seconds, then one last prompt
not sent before, and waits for the motion that answers it. Repeated --floods times on one
session; prints per flood and as medians: the prompts sent, the plans that arrived during
the flood (each prompt must not cancel the one before), the delay from the last prompt to
the start of its plan (what the engine's quiet-time rule decides: engine/streaming.py
`prompt_quiet_s`), the plan's own sampling time, and the two together: the last prompt's
motion after the flood's end.

    python bench/prompt_flood.py                      # 5 floods of 10 s at 50 prompts a second
    python bench/prompt_flood.py --floods 3 --rate 5  # a slow flood
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

PROMPTS = ["wave your right hand", "squat down", "raise both hands", "bow", "clap your hands"]
LAST = "kick the ball with your left foot"


def run_client(port: int, seconds: float, rate: float) -> dict:
    """One flood, then the last prompt: what arrived on the motion key, and when."""
    import zenoh

    from app.zenoh_bridge import client_config

    z = zenoh.open(client_config(f"tcp/127.0.0.1:{port}"))
    plans = []

    def on_plan(sample) -> None:
        message = json.loads(sample.payload.to_bytes())
        plans.append((time.time(), message["prompt"], message["task"], message["latency_ms"] / 1e3))

    subscriber = z.declare_subscriber("egoprimo/g1/motion", on_plan)
    time.sleep(1.0)
    start, k = time.time(), 0
    while time.time() < start + seconds:
        z.put("egoprimo/g1/prompt", PROMPTS[k % len(PROMPTS)])
        k += 1
        time.sleep(max(0.0, start + k / rate - time.time()))
    z.put("egoprimo/g1/prompt", LAST)
    end = time.time()

    def answer():  # the generation answering LAST (the forecasts after the last flood's answer carry it too)
        return next(((t, latency) for t, p, task, latency in plans if t >= end and p == LAST and task == "gen"), None)

    while time.time() < end + 10.0 and answer() is None:
        time.sleep(0.005)
    subscriber.undeclare()
    z.close()
    answer = answer()
    return {"sent": k + 1, "plans_during": sum(start < t < end for t, *_ in plans),
            "last_motion_s": None if answer is None else round(answer[0] - end, 3),
            "last_plan_start_s": None if answer is None else round(answer[0] - answer[1] - end, 3),
            "last_plan_sampling_s": None if answer is None else round(answer[1], 3)}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--floods", type=int, default=5, help="floods, one after another on one session")
    parser.add_argument("--seconds", type=float, default=10.0, help="each flood's length (wall s)")
    parser.add_argument("--rate", type=float, default=50.0, help="prompts a second")
    parser.add_argument("--out", type=Path, help="write the report as JSON here")
    parser.add_argument("--client-port", type=int, help=argparse.SUPPRESS)  # the sending process
    args = parser.parse_args()
    if args.client_port is not None:
        print(json.dumps(run_client(args.client_port, args.seconds, args.rate)))
        return
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.bench_live import live_app_session
    from app.zenoh_bridge import ZenohBridge, default_config

    port = _free_port()
    floods = []
    with live_app_session() as session:
        bridge = ZenohBridge(session, config=default_config(f"tcp/127.0.0.1:{port}"))
        bridge.start()
        try:
            session.wait_until(2.0)
            for n in range(args.floods):
                out = subprocess.run([sys.executable, __file__, "--client-port", str(port), "--seconds",
                                      str(args.seconds), "--rate", str(args.rate)],
                                     capture_output=True, text=True, timeout=args.seconds + 60)
                floods.append(json.loads(out.stdout.strip().splitlines()[-1]))
                print(f"flood {n + 1}: {floods[-1]}", flush=True)
                time.sleep(2.0)
        finally:
            bridge.close()
    summary = {"floods": len(floods), "rate_per_s": args.rate, "seconds": args.seconds, "cpus": os.cpu_count()}
    for key in ("plans_during", "last_plan_start_s", "last_plan_sampling_s", "last_motion_s"):
        values = [f[key] for f in floods if f[key] is not None]
        summary[f"{key}_median"] = statistics.median(values) if values else None
        summary[f"{key}_max"] = max(values) if values else None
    summary["unanswered"] = sum(f["last_motion_s"] is None for f in floods)
    for key, value in summary.items():
        print(f"  {key:28s} {value}")
    if args.out is not None:
        args.out.write_text(json.dumps({"summary": summary, "floods": floods}, indent=1))
        print(f"results: {args.out}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    main()
