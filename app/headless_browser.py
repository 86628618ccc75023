"""A headless Chromium driven over the DevTools protocol: what the browser-view tests and
`egoprimo bench --only view` use to be "a person with the page open".

    with HeadlessBrowser() as browser:          # Debian's `chromium` (or $EGOPRIMO_CHROMIUM)
        browser.open("http://127.0.0.1:8080")
        browser.wait_for("document.body.innerText.includes('Prompt')")
        png = browser.screenshot()              # PNG bytes

WebGL runs on SwiftShader (software), so the 3D scene renders without a GPU. Only the
handful of DevTools calls the tests need are here: navigate, evaluate, screenshot.
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import re
import shutil
import subprocess
import tempfile
import threading
import time

from engine.errors import EgoPriMoError

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
PROFILE_CLEANUP_TRIES = 10  # its temporary profile, removed when it is closed: 0.2 s apart


# the input beside a <label> (viser's GUI rows: the label, then the input in the same row);
# focus it and select what it holds
_FOCUS_INPUT = """(() => {
  const label = Array.from(document.querySelectorAll('label')).find(l => l.innerText.trim() === %s);
  let input = null;
  for (let row = label; row && !input; row = row.parentElement) {
    input = row.querySelector('input:not([type]), input[type=text], textarea');
  }
  if (!input) return false;
  input.focus(); input.select(); return true;
})()"""
_CLICK_BUTTON = """(() => {
  const button = Array.from(document.querySelectorAll('button')).find(b => b.innerText.trim() === %s);
  if (!button) return false;
  button.click(); return true;
})()"""


class BrowserError(EgoPriMoError, RuntimeError):
    """Chromium is missing, did not start, or a page did not do what was waited for."""


def find_chromium() -> str | None:
    explicit = os.environ.get("EGOPRIMO_CHROMIUM")
    if explicit:
        return explicit
    return next((path for path in map(shutil.which, CHROMIUM_NAMES) if path), None)


class HeadlessBrowser:
    def __init__(self, width: int = 1280, height: int = 800, timeout_s: float = 60.0):
        self.width, self.height, self.timeout_s = int(width), int(height), float(timeout_s)
        self._process: subprocess.Popen | None = None
        self._socket = None
        self._ids = itertools.count(1)
        self._profile: tempfile.TemporaryDirectory | None = None

    def __enter__(self) -> HeadlessBrowser:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        from urllib.request import urlopen

        from websockets.sync.client import connect

        binary = find_chromium()
        if binary is None:
            raise BrowserError("no Chromium found (apt-get install chromium, or set EGOPRIMO_CHROMIUM)")
        self._profile = tempfile.TemporaryDirectory(prefix="egoprimo-chromium-")
        self._process = subprocess.Popen(
            [binary, "--headless", "--no-sandbox", "--disable-gpu-sandbox", "--enable-unsafe-swiftshader",
             "--use-angle=swiftshader", "--no-first-run", "--disable-extensions", "--remote-debugging-port=0",
             f"--user-data-dir={self._profile.name}", f"--window-size={self.width},{self.height}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        port = self._devtools_port()
        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                with urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as response:
                    pages = [t for t in json.load(response) if t.get("type") == "page"]
                if pages:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise BrowserError("Chromium started but opened no page")
            time.sleep(0.2)
        self._socket = connect(pages[0]["webSocketDebuggerUrl"], max_size=64 * 2**20, open_timeout=self.timeout_s)
        self.call("Page.enable")
        self.call("Runtime.enable")

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
        if self._process is not None:
            self._process.terminate()
            try:
                self._process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._process.kill()
            self._process = None
        if self._profile is not None:
            for _ in range(PROFILE_CLEANUP_TRIES):  # Chromium's helper processes may still be writing into it
                try:
                    self._profile.cleanup()
                    break
                except OSError:
                    time.sleep(0.2)
            self._profile = None

    # -- DevTools
    def call(self, method: str, **params) -> dict:
        """One DevTools command; its result (events that arrive meanwhile are dropped)."""
        request_id = next(self._ids)
        self._socket.send(json.dumps({"id": request_id, "method": method, "params": params}))
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BrowserError(f"Chromium did not answer {method} in {self.timeout_s:g} s")
            message = json.loads(self._socket.recv(timeout=remaining))
            if message.get("id") == request_id:
                if "error" in message:
                    raise BrowserError(f"{method}: {message['error'].get('message')}")
                return message.get("result", {})

    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str):
        """The value of a JavaScript expression in the page (awaited if it is a promise)."""
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise BrowserError(f"{expression[:80]!r} threw: {result['exceptionDetails'].get('text')}")
        return result.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout_s: float | None = None, what: str | None = None):
        """Evaluate until the expression is truthy; its value."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        problem = ""
        while True:
            try:
                value = self.evaluate(expression)
            except BrowserError as error:  # the page may still be loading
                value, problem = None, f" (last: {error})"
            if value:
                return value
            if time.monotonic() > deadline:
                raise BrowserError(f"the page never showed {what or expression!r}{problem}")
            time.sleep(0.25)

    def type_into(self, label: str, text: str) -> None:
        """Type text into the input whose label (the text beside it) is `label`, as keystrokes would."""
        found = self.evaluate(_FOCUS_INPUT % json.dumps(label))
        if not found:
            raise BrowserError(f"the page has no input labelled {label!r}")
        self.call("Input.insertText", text=text)

    def click(self, button_text: str) -> None:
        """Click the button that reads `button_text`."""
        if not self.evaluate(_CLICK_BUTTON % json.dumps(button_text)):
            raise BrowserError(f"the page has no button {button_text!r}")

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def _devtools_port(self) -> int:
        deadline = time.monotonic() + self.timeout_s
        seen = []
        while time.monotonic() < deadline:
            line = self._process.stderr.readline()
            if not line:
                if self._process.poll() is not None:
                    break
                continue
            seen.append(line)
            match = re.search(r"DevTools listening on ws://[^:]+:(\d+)/", line)
            if match:
                # keep draining stderr so Chromium never blocks on a full pipe
                threading.Thread(target=lambda: [None for _ in self._process.stderr], daemon=True).start()
                return int(match.group(1))
        raise BrowserError("Chromium did not start: " + "".join(seen[-5:]).strip())
