"""Fuzz the live app over Zenoh: a second process sends malformed payloads of 16 kinds to
a running live session (the shipped model, the simulated G1, the bridge on a loopback
port) and checks that each one is answered on the error key, in time, while the session
keeps running.

    python bench/zenoh_fuzz.py                            # 10,000 payloads at 1,000 a second, --source zenoh
    python bench/zenoh_fuzz.py --payloads 2000 --rate 0   # as fast as Zenoh takes them
    python bench/zenoh_fuzz.py --source sim --out fuzz.json

Prints: sent, answered, answered late (more than --late-s after being sent), not
answered, crashes (the control loop, a bridge thread or the model's process dead, or a
traceback logged), the resident memory of the app's two processes before and after the
payloads (after an idle stretch as long as the sending, whose own growth, the session
warming up, is printed apart), and the real-time factor's minimum while the payloads came. Answers are matched to payloads by
their "id" where the payload carries one, otherwise in order per key (each key's payloads
are handled in the order sent).

The kinds: random bytes, invalid UTF-8, JSON of the wrong types, JSON nested 5,000 deep,
oversized payloads (70 KB prompts, 5 MB frames), corrupt PNGs, image bombs (PNG headers
saying 8000 x 8000), NaN and 1e308 poses, zero quaternions, unknown commands, commands the
network may not give (/record start with a path, /steps 100, /quit), prompts with escape
sequences, empty and over-long prompts, and bad ids.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import random
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

KEYS = ("prompt", "cmd", "ego/frame", "ego/pose")


def _png_header(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))


def payload_kinds(rng: random.Random) -> list[tuple[str, object]]:
    """(kind name, make(k) -> (key, payload bytes, id or None)) for each malformed kind."""

    def with_id(key, message):
        return lambda k: (key, json.dumps({**message, "id": k}).encode(), k)

    def plain(key, make):
        return lambda k: (key, make(), None)

    def random_bytes():  # starts with a byte no UTF-8 text, PNG or JPEG starts with
        return b"\xfe" + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))

    def wrong_types(k):
        key, message = rng.choice([("prompt", {"text": 5}), ("cmd", {"cmd": None}), ("prompt", {"text": ["wave"]}),
                                   ("ego/pose", {"position_m": "here"})])
        return key, json.dumps({**message, "id": k}).encode(), k

    bomb = _png_header(8000, 8000) + bytes(180_000)
    corrupt_png = _png_header(64, 48) + bytes(rng.randrange(256) for _ in range(500))
    return [
        ("random bytes", lambda k: (rng.choice(KEYS), random_bytes(), None)),
        ("invalid UTF-8", lambda k: (rng.choice(("prompt", "cmd")), b"wave \xc3\x28 hand", None)),
        ("wrong JSON types", wrong_types),
        ("deep nesting", plain("cmd", lambda: b'{"cmd": ' + b"[" * 5000 + b"]" * 5000 + b"}")),
        ("oversized prompt", plain("prompt", lambda: b"x" * (70 * 1024))),
        ("oversized frame", plain("ego/frame", lambda: b"\xff\xd8" + bytes(5 * 2**20))),
        ("corrupt PNG", plain("ego/frame", lambda: corrupt_png)),
        ("image bomb", plain("ego/frame", lambda: bomb)),
        ("NaN pose", with_id("ego/pose", {"position_m": [float("nan"), 0, 1], "quat_wxyz": [1, 0, 0, 0]})),
        ("huge pose", with_id("ego/pose", {"position_m": [1e308, 0, 1], "quat_wxyz": [1, 0, 0, 0]})),
        ("zero quaternion", with_id("ego/pose", {"position_m": [0, 0, 1], "quat_wxyz": [0, 0, 0, 0]})),
        ("unknown command", with_id("cmd", {"cmd": "/fly away"})),
        ("network-refused command", lambda k: with_id("cmd", {"cmd": rng.choice(
            ["/record start /tmp/egoprimo-fuzz/f.mcap", "/record start ../f.mcap", "/steps 100", "/quit"])})(k)),
        ("escape sequences", with_id("prompt", {"text": "wave \x1b[2J\x1b[31m your hand"})),
        ("empty or over-long prompt", lambda k: rng.choice([("prompt", b"   ", None),
                                                             ("prompt", json.dumps({"text": "y" * 400, "id": k}).encode(),
                                                              k)])),
        ("bad id", plain("prompt", lambda: json.dumps({"text": "bow", "id": {"nested": [1, 2]}}).encode())),
    ]


def run_client(port: int, n: int, rate: float, late_s: float, seed: int) -> dict:
    """Send n payloads to the bridge on port (rate a second; 0: as fast as Zenoh takes them);
    the report of what was answered, and when."""
    import zenoh

    from app.zenoh_bridge import client_config

    rng = random.Random(seed)
    kinds = payload_kinds(rng)
    z = zenoh.open(client_config(f"tcp/127.0.0.1:{port}"))
    lock = threading.Lock()
    by_id: dict[int, float] = {}  # id -> send time (wall s)
    in_order: dict[str, list[float]] = {key: [] for key in KEYS}  # per key, send times of payloads without an id
    latencies: list[float] = []
    unmatched = [0]

    def on_error(sample) -> None:
        now = time.time()
        message = json.loads(sample.payload.to_bytes())
        key = message.get("key", "").removeprefix("egoprimo/g1/")
        with lock:
            sent = by_id.pop(message["id"], None) if isinstance(message.get("id"), int) else None
            if sent is None and in_order.get(key):
                sent = in_order[key].pop(0)
            if sent is None:
                unmatched[0] += 1
            else:
                latencies.append(now - sent)

    subscriber = z.declare_subscriber("egoprimo/g1/error", on_error)
    time.sleep(1.0)
    counts: dict[str, int] = {}
    start = time.time()
    for k in range(n):
        name, make = kinds[k % len(kinds)]
        key, payload, request_id = make(k)
        counts[name] = counts.get(name, 0) + 1
        with lock:
            if request_id is None:
                in_order[key].append(time.time())
            else:
                by_id[request_id] = time.time()
        z.put(f"egoprimo/g1/{key}", payload, congestion_control=zenoh.CongestionControl.BLOCK)
        if rate > 0:
            time.sleep(max(0.0, start + (k + 1) / rate - time.time()))
    last_sent = time.time()
    while time.time() < last_sent + 10.0:
        with lock:
            if len(latencies) >= n:
                break
        time.sleep(0.05)
    time.sleep(0.5)
    subscriber.undeclare()
    z.close()
    with lock:
        return {"sent": n, "answered": len(latencies), "late": sum(t > late_s for t in latencies),
                "latency_max_s": round(max(latencies), 3) if latencies else None,
                "latency_median_s": round(sorted(latencies)[len(latencies) // 2], 4) if latencies else None,
                "unmatched_answers": unmatched[0], "send_s": round(last_sent - start, 2), "kinds": counts}


class _TracebackCounter(logging.Handler):
    """Counts log records that carry a traceback (a payload must never print one)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.tracebacks = 0

    def emit(self, record) -> None:
        if record.exc_info:
            self.tracebacks += 1


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_server(args) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.bench_live import live_app_session, total_rss_mb
    from app.zenoh_bridge import ZenohBridge, default_config

    counter = _TracebackCounter()
    logging.getLogger().addHandler(counter)
    port = _free_port()
    print(f"starting the live app (--source {args.source}) with its Zenoh bridge on tcp/127.0.0.1:{port} ...",
          flush=True)
    with live_app_session(source=args.source) as session:
        bridge = ZenohBridge(session, config=default_config(f"tcp/127.0.0.1:{port}"))
        bridge.start()
        try:
            session.wait_until(2.0)
            rss_start = total_rss_mb(session)
            # the session's own growth as it warms up (first plans, caches) is not the payloads': measure it
            # over an idle stretch as long as the sending will take, then count the growth after that
            idle_s = min(args.payloads / args.rate if args.rate > 0 else 2.0, 20.0)
            print(f"idle for {idle_s:.0f} s (the session's own memory growth), then {args.payloads} payloads ...",
                  flush=True)
            time.sleep(idle_s)
            rss_before = total_rss_mb(session)
            client = subprocess.Popen([sys.executable, __file__, "--client-port", str(port), "--payloads",
                                       str(args.payloads), "--rate", str(args.rate), "--late-s", str(args.late_s),
                                       "--seed", str(args.seed)], stdout=subprocess.PIPE, text=True)
            rtfs = []
            while client.poll() is None:
                time.sleep(0.5)
                rtf = session.real_time_factor()
                if rtf == rtf:
                    rtfs.append(rtf)
            report = json.loads(client.stdout.read().strip().splitlines()[-1])
            time.sleep(1.0)
            rss_after = total_rss_mb(session)
            threads = {t.name for t in threading.enumerate()}
            dead = [name for name in ("control", "planner", "zenoh-out", "zenoh-in-prompt", "zenoh-in-cmd",
                                      "zenoh-in-cmd-urgent", "zenoh-in-ego-frame", "zenoh-in-ego-pose")
                    if name not in threads]
            model_alive = session.engine.model.alive
            crashes = len(dead) + (not model_alive) + counter.tracebacks
            report.update({"crashes": crashes, "dead_threads": dead, "model_process_alive": model_alive,
                           "tracebacks_logged": counter.tracebacks, "rss_idle_growth_mb": round(rss_before - rss_start, 1),
                           "rss_before_mb": round(rss_before, 1),
                           "rss_after_mb": round(rss_after, 1), "rss_growth_mb": round(rss_after - rss_before, 1),
                           "rtf_min_during": round(min(rtfs), 3) if rtfs else None,
                           "rtf_median_during": round(sorted(rtfs)[len(rtfs) // 2], 3) if rtfs else None,
                           "dropped_unread": bridge.dropped, "source": args.source, "rate_per_s": args.rate,
                           "cpus": os.cpu_count()})
        finally:
            bridge.close()
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--payloads", type=int, default=10_000, help="how many malformed payloads to send")
    parser.add_argument("--rate", type=float, default=1000.0, help="payloads a second (0: as fast as Zenoh takes them)")
    parser.add_argument("--late-s", type=float, default=1.0, help="an answer later than this (s) counts as late")
    parser.add_argument("--source", choices=("zenoh", "sim"), default="zenoh",
                        help="the session's egocentric source: zenoh decodes the frames sent, sim refuses them")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="write the report as JSON here")
    parser.add_argument("--client-port", type=int, help=argparse.SUPPRESS)  # the sending process
    args = parser.parse_args()
    if args.client_port is not None:
        print(json.dumps(run_client(args.client_port, args.payloads, args.rate, args.late_s, args.seed)))
        return
    report = run_server(args)
    for key in ("sent", "answered", "late", "latency_median_s", "latency_max_s", "unmatched_answers", "crashes",
                "rss_idle_growth_mb", "rss_before_mb", "rss_after_mb", "rss_growth_mb", "rtf_min_during", "rtf_median_during",
                "dropped_unread", "send_s"):
        print(f"  {key:22s} {report[key]}")
    print("  kinds: " + ", ".join(f"{name} {n}" for name, n in report["kinds"].items()))
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=1))
        print(f"results: {args.out}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    main()
