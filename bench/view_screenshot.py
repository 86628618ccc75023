"""The browser view's picture in the README: a live session in the default furnished room
(robot.world: the table, the chair, the box and the ball ahead of the robot), a prompt typed
in the page, a headless Chromium's screenshot a few seconds later.

    python bench/view_screenshot.py [--prompt "raise both hands"] [--scene default]
                                    [--out docs/images/browser_view.png]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--prompt", default="raise both hands")
    parser.add_argument("--after", type=float, default=2.5, help="seconds of session clock after the prompt")
    parser.add_argument("--scene", default="default", help="the world, as `egoprimo run --scene` takes it")
    parser.add_argument("--out", type=Path, default=Path("docs/images/browser_view.png"))
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.headless_browser import HeadlessBrowser
    from app.live_session import LiveSession, SessionConfig
    from app.view import BrowserView
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.model_process import ModelProcess
    from robot.world import resolve_scene

    scene = resolve_scene(args.scene)  # a bad --scene fails before the model loads
    session = LiveSession(ModelProcess(shipped_checkpoint_dir()), SessionConfig(scene=scene), say=print)
    session.start()
    view = BrowserView(session, port=8095)
    view.start()
    try:
        with HeadlessBrowser(width=1400, height=860) as browser:
            browser.open(view.url)
            browser.wait_for("document.body && document.body.innerText.includes('Egocentric camera')",
                             timeout_s=120, what="the side panel")
            time.sleep(3.0)
            # the page's notice that WebGL runs in software (here it does: no GPU) is closed for the picture
            browser.evaluate("document.querySelectorAll('.mantine-Notification-root button').forEach(b => b.click())")
            browser.type_into("Prompt", args.prompt)
            time.sleep(1.0)
            browser.click("Send")
            session.wait_until(session.clock_s + args.after, timeout_s=60)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_bytes(browser.screenshot())
    finally:
        view.close()
        session.close()
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
