"""The terminal REPL (prompt-toolkit): free text is a prompt, slash commands steer the session.

History lives in `history_path()` (~/.local/state/egoprimo/history), commands complete
with Tab, and the bottom toolbar shows the mode, the real-time factor and the re-plan
latency, refreshed twice a second. The simulation runs on its own thread, so typing never
blocks it; messages from the session (falls, engine errors) print above the prompt.
"""

from __future__ import annotations

import os
from pathlib import Path

from app.live_session import HELP, LiveSession

PROMPT = "egoprimo> "


def history_path() -> Path:
    base = Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state"))
    return base / "egoprimo" / "history"


def run_repl(session: LiveSession, history: Path | None = None, input=None, output=None, print_fn=print) -> int:
    """Read lines until /quit or end of input (Ctrl-D); Ctrl-C clears the line. Returns 0."""
    from prompt_toolkit import PromptSession
    from prompt_toolkit.completion import WordCompleter
    from prompt_toolkit.history import FileHistory, InMemoryHistory
    from prompt_toolkit.patch_stdout import patch_stdout

    if history is None:
        history = history_path()
    try:
        history.parent.mkdir(parents=True, exist_ok=True)
        store = FileHistory(str(history))
    except OSError:
        store = InMemoryHistory()
    words = sorted({key.split()[0] for key in HELP} | {"generate", "mimic", "start", "stop"})
    prompt_session = PromptSession(
        history=store, completer=WordCompleter(words, sentence=True), input=input, output=output,
        bottom_toolbar=lambda: " " + session.status_line(), refresh_interval=0.5)
    with patch_stdout(raw=True):
        while session.running:
            try:
                line = prompt_session.prompt(PROMPT)
            except KeyboardInterrupt:
                continue
            except EOFError:
                break
            if not line.strip():
                print_fn("(empty line: type a prompt such as 'wave your right hand', or /help)")
                continue
            answer = session.handle(line)
            print_fn(answer.text)
            if answer.quit:
                break
    return 0
