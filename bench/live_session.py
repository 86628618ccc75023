"""Benchmark the live session on this machine with everything running (see
app/bench_live.py): prompt-to-motion latency, re-plan latency, real-time factor and
memory growth, as JSON. `egoprimo bench` runs the same measurement (section "live").

    python bench/live_session.py --duration 600 --out live.json    # the issue's 10-minute run
    python bench/live_session.py --duration 600 --prompts all      # ... with walks, turns, kicks among 13 kinds
"""

from __future__ import annotations

import argparse
import json
import os


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds (run in real time)")
    parser.add_argument("--every", type=float, default=5.0, help="a new prompt every this many seconds")
    parser.add_argument("--prompts", choices=("bench", "all"), default="bench",
                        help="bench: the live bench's seven gestures; all: thirteen kinds, walks, turns, a side step, "
                             "a kick and a reach among them")
    parser.add_argument("--out", help="write the numbers as JSON here")
    args = parser.parse_args()
    from app.bench_live import ALL_KINDS_PROMPTS, PROMPTS, bench_live

    prompts = ALL_KINDS_PROMPTS if args.prompts == "all" else PROMPTS
    result = {**bench_live(args.duration, args.every, prompts=prompts), "cpus": os.cpu_count()}
    print(json.dumps(result, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
        print(f"results: {args.out}")


if __name__ == "__main__":
    main()
