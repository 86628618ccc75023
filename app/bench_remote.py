"""The live app steered from outside (`egoprimo bench --only remote`): a Zenoh client in its
own Zenoh session sends prompts and waits for the motion that answers each, while a
headless Chromium keeps the browser view open. Reports the Zenoh prompt-to-motion latency
(the prompt put -> the first `motion` message for it received, wall clock) first without a
browser, then the view's scene update rate with the browser connected, with the latency and
the session's real-time factor meanwhile (here the browser renders WebGL in software on the
same 2 cores as everything else). Without a Chromium on the machine the browser half is
skipped with one line saying why (its figures are left out), unless
EGOPRIMO_REQUIRE_BROWSER=1 (CI), where a missing browser is an error.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time

import numpy as np

from app.bench_live import PROMPTS


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bench_remote(duration_s: float = 60.0, every_s: float = 4.0, say=print, session=None) -> dict[str, float]:
    """Half of `duration_s` (session clock) with Zenoh prompts only, half with a browser on the view too;
    on a fresh live session, or on `session` (from app.bench_live.live_app_session), left running."""
    if session is None:
        from app.bench_live import live_app_session

        with live_app_session() as session:
            return bench_remote(duration_s, every_s, say, session)
    import zenoh

    from app.headless_browser import HeadlessBrowser
    from app.view import BrowserView
    from app.zenoh_bridge import ZenohBridge, client_config, default_config

    zenoh_port = _free_port()
    bridge = ZenohBridge(session, config=default_config(f"tcp/127.0.0.1:{zenoh_port}"))
    bridge.start()
    view = BrowserView(session, port=_free_port())
    view.start()
    client = zenoh.open(client_config(f"tcp/127.0.0.1:{zenoh_port}"))
    answered: dict[str, float] = {}
    lock = threading.Lock()

    def on_motion(sample) -> None:
        prompt = json.loads(sample.payload.to_bytes())["prompt"]
        with lock:
            answered.setdefault(prompt, time.perf_counter())

    subscriber = client.declare_subscriber("egoprimo/g1/motion", on_motion)
    k = next(i for i, p in enumerate(PROMPTS) if p != session.engine.status().prompt)  # a prompt that changes it

    def send_prompts(seconds: float) -> tuple[list, list, list]:
        """A prompt every every_s for `seconds` of session clock: (latencies s, view rates, RTFs)."""
        nonlocal k
        latencies, rates, rtfs = [], [], []
        start = session.clock_s
        next_prompt, next_sample = start + 1.0, start + 2.0
        while session.clock_s < start + seconds and session.running:
            if session.clock_s >= next_prompt:
                prompt = PROMPTS[k % len(PROMPTS)]  # never the one before: its first motion is the answer
                with lock:
                    answered.pop(prompt, None)
                sent = time.perf_counter()
                client.put("egoprimo/g1/prompt", prompt)
                while prompt not in answered and time.perf_counter() < sent + 10.0:
                    time.sleep(0.002)
                if prompt in answered:
                    latencies.append(answered[prompt] - sent)
                else:
                    say(f"  no motion for {prompt!r} in 10 s")
                k += 1
                next_prompt += every_s
            if session.clock_s >= next_sample:
                rates.append(view.update_rate_hz())
                rtfs.append(session.real_time_factor())
                next_sample += 1.0
            time.sleep(0.01)
        return latencies, rates, rtfs

    browser_missing = browser_skip_reason()
    watched = rates = rtf_watched = None
    try:
        alone, _, rtf_alone = send_prompts(duration_s / 2)  # no browser: what Zenoh itself costs
        if browser_missing:
            say(f"  skipped the browser half: {browser_missing}")
        else:
            with HeadlessBrowser() as browser:
                browser.open(view.url)
                browser.wait_for("document.body && document.body.innerText.includes('Egocentric camera')",
                                 timeout_s=120, what="the browser view")
                watched, rates, rtf_watched = send_prompts(duration_s / 2)
    finally:
        subscriber.undeclare()
        client.close()
        view.close()
        bridge.close()

    def ms(latencies: list) -> np.ndarray:
        return 1e3 * np.array(latencies) if latencies else np.array([np.nan])

    median = lambda values: float(np.nanmedian(values)) if len(values) else float("nan")  # noqa: E731
    results = {"zenoh_prompt_to_motion_ms_median": float(np.median(ms(alone))),
               "zenoh_prompt_to_motion_ms_max": float(ms(alone).max()),
               "zenoh_prompts_answered": float(len(alone)),
               "live_rtf_median_zenoh_no_browser": median(rtf_alone)}
    if watched is not None:
        results.update({"view_updates_per_s_median_browser_connected": median(rates),
                        "zenoh_prompt_to_motion_ms_median_browser_connected": float(np.median(ms(watched))),
                        "live_rtf_median_browser_connected": median(rtf_watched)})
    return results


def browser_skip_reason() -> str:
    """Why the browser half cannot run here ("" when it can): no Chromium on this machine.
    With EGOPRIMO_REQUIRE_BROWSER=1 (CI) a missing Chromium is an error, not a skip."""
    from app.headless_browser import BrowserError, find_chromium

    if find_chromium() is not None:
        return ""
    if os.environ.get("EGOPRIMO_REQUIRE_BROWSER") == "1":
        raise BrowserError("no Chromium found and EGOPRIMO_REQUIRE_BROWSER=1: apt-get install chromium, or set "
                           "EGOPRIMO_CHROMIUM")
    return "no Chromium on this machine (apt-get install chromium, or set EGOPRIMO_CHROMIUM, to measure the view)"


if __name__ == "__main__":
    for key, value in bench_remote().items():
        print(f"{key:50s} {value:10.2f}")
