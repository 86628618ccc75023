"""The model the streaming engine plans with: in this process, or in a process of its own.

    model = ModelProcess(shipped_checkpoint_dir())    # the live app: the model gets its own core
    model = InProcessModel(load_checkpoint(path))     # tests, notebooks: no second process
    clip = model.generate("wave your right hand", None, task="gen", steps=5, seed=0, guidance=2.5)
    features = model.encode_image(frame)              # (H, W, 3) uint8 RGB -> (1280,) EfficientNet-Lite0
    model.cancel()      # every generate() asked for before now stops at its next model call
    model.close()

Both do the same thing, `engine.generate.generate_motion` and the egocentric image
encoder, with the same arguments and results. `ModelProcess` runs them in a child
process (spawned, one torch thread by default; bfloat16 autocast where it is faster than
float32, which the child times at start: see `faster_precision`) and talks to it over a pipe: the control
loop's Python (placo, MuJoCo, retargeting) and the model's then never wait for one
interpreter lock, and the model has about one of the two cores to itself. Calls from
several threads are served one at a time, in the order they arrive. A request the model
refuses raises the same error here as in-process (GenerateError, StreamError, ...), one
cancelled raises GenerationCancelled; a
child that dies raises ModelProcessError naming its exit code, and the next call starts
a fresh one.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import statistics
import threading
import time
import traceback
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from engine.checkpoint import read_model_config
from engine.data.clip import Clip
from engine.errors import EgoPriMoError

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 180.0  # loading torch, the checkpoint and both encoders on a busy machine
PRECISIONS = ("auto", "float32", "bfloat16")  # auto: whichever faster_precision times faster


PRECISION_PROBE = dict(steps=2, duration_s=3.0, guidance=1.0)  # a 3 s answer's window, two passes
PRECISION_PROBE_REPEATS = 3


@dataclass(frozen=True)
class PrecisionChoice:
    """What `faster_precision` chose, and the times it chose from (ms, medians)."""

    bf16: bool
    float32_ms: float
    bfloat16_ms: float

    def describe(self) -> str:
        chosen = "bfloat16 autocast" if self.bf16 else "float32"
        return f"{chosen} (a probe window: float32 {self.float32_ms:.0f} ms, bfloat16 {self.bfloat16_ms:.0f} ms)"


def faster_precision(checkpoint) -> PrecisionChoice:
    """Time the network on one probe window in float32 and under bfloat16 autocast (in
    turn, PRECISION_PROBE_REPEATS times each, after a warm-up) and choose the faster.

    Where bf16 matrix units are native (AMX, AVX-512 BF16, a CUDA GPU) bf16 wins; where
    oneDNN emulates bf16 (AVX-512 without BF16: it still reports bf16 "supported") it is
    about 2x slower than float32, so no CPU flag decides this, the clock does."""
    from engine.generate import generate_motion

    def timed(bf16: bool) -> float:
        started = time.perf_counter()
        generate_motion(checkpoint, None, None, task="gen", bf16=bf16, **PRECISION_PROBE)
        return time.perf_counter() - started

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Mismatch dtype between input and weight")
        timed(False), timed(True)  # warm-up: first calls allocate and pick kernels
        times = {False: [], True: []}
        for _ in range(PRECISION_PROBE_REPEATS):
            for bf16 in (False, True):
                times[bf16].append(timed(bf16))
    f32, bf = (1e3 * statistics.median(times[key]) for key in (False, True))
    return PrecisionChoice(bf16=bf < f32, float32_ms=f32, bfloat16_ms=bf)


class ModelProcessError(EgoPriMoError, RuntimeError):
    """The model's process could not start, or died (the message says how)."""


class PlanningModel(Protocol):
    """What the streaming engine needs of a model (both classes below are one)."""

    model_config: object  # the checkpoint's ModelConfig (t_max, ...)

    def generate(self, prompt: str | None, clip: Clip | None, **options) -> Clip: ...

    def encode_image(self, image: np.ndarray) -> np.ndarray: ...

    def cancel(self) -> None: ...

    def close(self) -> None: ...


class InProcessModel:
    """The model in this process. `checkpoint`: a LoadedCheckpoint; the encoders are made
    on first use unless given (tests share one text encoder)."""

    def __init__(self, checkpoint, text_encoder=None, image_encoder=None, bf16: bool = False):
        self.checkpoint = checkpoint
        self.bf16 = bool(bf16)
        if self.bf16:  # torch notes, per call, that RMSNorm's float32 weight meets bf16 input: expected here
            warnings.filterwarnings("ignore", message="Mismatch dtype between input and weight")
        self.model_config = checkpoint.model_config
        self._text_encoder = text_encoder
        self._image_encoder = image_encoder
        self._lock = threading.Lock()
        self._calls = _CallNumbers()

    def generate(self, prompt: str | None, clip: Clip | None, **options) -> Clip:
        """engine.generate.generate_motion(checkpoint, prompt, clip, **options)."""
        number = self._calls.next()
        return self._generate(prompt, clip, lambda: self._calls.cancelled(number), options)

    def _generate(self, prompt: str | None, clip: Clip | None, cancelled, options: dict) -> Clip:
        from engine.generate import generate_motion

        with self._lock:
            if self._text_encoder is None and prompt:
                from engine.encoders import TextEncoder

                self._text_encoder = TextEncoder()
            return generate_motion(self.checkpoint, prompt, clip, text_encoder=self._text_encoder,
                                   image_encoder=self._image_encoder, cancelled=cancelled, bf16=self.bf16,
                                   **options)

    def cancel(self) -> None:
        """Stop every generate() called before now (it raises GenerationCancelled)."""
        self._calls.cancel_all()

    def encode_image(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> float32 EfficientNet-Lite0 features: (1280,) pooled, or the
        (g, g, 1280) cells for a model with image_grid g (its frame token is their mean)."""
        grid = self.checkpoint.model_config.image_grid
        with self._lock:
            if self._image_encoder is None:
                from engine.encoders import ImageEncoder

                self._image_encoder = ImageEncoder()
            encoded = self._image_encoder.encode(np.asarray(image)[None], grid=grid)
            return np.asarray(encoded.grid[0] if grid else encoded.pooled[0], np.float32)

    def close(self) -> None:
        pass


class ModelProcess:
    """The model in a spawned child process (see the module doc). Starting it loads the
    checkpoint and both encoders there (seconds); `close()` ends it."""

    def __init__(self, checkpoint_dir: str | os.PathLike[str], torch_threads: int = 1, device: str = "cpu",
                 precision: str = "auto"):
        if precision not in PRECISIONS:
            raise ModelProcessError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        self.checkpoint_dir = Path(checkpoint_dir)
        self.torch_threads = int(torch_threads)
        self.device = device
        self.precision = precision  # "auto" becomes float32 or bfloat16 once the child has timed both
        self.precision_choice: PrecisionChoice | None = None  # what "auto" chose, and from which times
        self.model_config = read_model_config(self.checkpoint_dir)  # a bad folder fails here, clearly
        self._lock = threading.Lock()
        self._process = None
        self._conn = None
        self._closed = False
        self._numbers = _CallNumbers(multiprocessing.get_context("spawn").Value("q", 0, lock=False))
        self._start()

    # -- the two calls
    def generate(self, prompt: str | None, clip: Clip | None, **options) -> Clip:
        """engine.generate.generate_motion(checkpoint, prompt, clip, **options), in the child."""
        return self._call("generate", self._numbers.next(), prompt, clip, options)

    def cancel(self) -> None:
        """Stop every generate() called before now, in the child too (GenerationCancelled)."""
        self._numbers.cancel_all()

    def encode_image(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (1280,) float32 pooled EfficientNet-Lite0 features, in the child."""
        return self._call("encode_image", np.ascontiguousarray(image))

    @property
    def bf16(self) -> bool:
        """The child runs the network under bfloat16 autocast."""
        return self.precision == "bfloat16"

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    @property
    def alive(self) -> bool:
        """The model's process is running."""
        return self._process is not None and self._process.is_alive()

    def close(self) -> None:
        with self._lock:
            self._closed = True
            if self._process is None:
                return
            try:
                self._conn.send(("close",))
            except (OSError, BrokenPipeError):
                pass
            self._process.join(timeout=10.0)
            if self._process.is_alive():
                self._process.kill()
                self._process.join(timeout=5.0)
            self._conn.close()
            self._process = self._conn = None

    # -- plumbing
    def _start(self) -> None:
        context = multiprocessing.get_context("spawn")  # fork would copy the caller's threads and GL state
        parent, child = context.Pipe(duplex=True)
        process = context.Process(target=_serve, name="egoprimo-model", daemon=True,
                                  args=(child, str(self.checkpoint_dir), self.torch_threads, self.device,
                                        self._numbers.cancel_below, self.precision))
        process.start()
        child.close()
        if not parent.poll(READY_TIMEOUT_S):
            process.kill()
            raise ModelProcessError(f"the model process did not start within {READY_TIMEOUT_S:g} s "
                                    f"(checkpoint {self.checkpoint_dir})")
        try:
            reply = parent.recv()
        except EOFError:
            process.join(timeout=5.0)
            raise ModelProcessError(
                f"the model process exited while starting (exit code {process.exitcode}; its error is above); "
                f"checkpoint {self.checkpoint_dir}. A script that starts a ModelProcess must do it under "
                "`if __name__ == '__main__':` (the child re-imports the script)") from None
        if reply[0] != "ready":
            process.join(timeout=5.0)
            raise ModelProcessError(f"the model process could not load {self.checkpoint_dir}: {reply[2]}")
        self._process, self._conn = process, parent
        if reply[1] is not None:  # "auto" resolved: a restarted child keeps the choice, unprobed
            self.precision_choice = reply[1]
            self.precision = "bfloat16" if reply[1].bf16 else "float32"
            log.info("the model process runs %s", reply[1].describe())

    def _call(self, name: str, *args):
        with self._lock:
            if self._closed:
                raise ModelProcessError(f"{name} after close(): this model's process has ended")
            if self._process is None:
                self._start()
            try:
                self._conn.send((name, *args))
                reply = self._conn.recv()
            except (EOFError, OSError, BrokenPipeError):
                process = self._process
                process.join(timeout=5.0)
                self._process = self._conn = None
                raise ModelProcessError(
                    f"the model process died during {name} (exit code {process.exitcode}); "
                    f"the next call starts a fresh one") from None
        if reply[0] == "ok":
            return reply[1]
        error = reply[1]
        if isinstance(error, BaseException):
            try:
                raise error
            finally:  # no cycle error -> traceback -> this frame -> error: it would keep the request's arrays
                del error, reply
        raise ModelProcessError(f"{name} failed in the model process: {reply[2]}")


def _serve(conn, checkpoint_dir: str, torch_threads: int, device: str, cancel_below, precision: str) -> None:
    """The child: load once (for precision "auto", time both and choose), then answer
    requests until "close" or the parent goes away."""
    try:
        import torch

        torch.set_num_threads(torch_threads)
        from engine.checkpoint import load_checkpoint
        from engine.encoders import TextEncoder

        checkpoint = load_checkpoint(checkpoint_dir, device=device)
        choice = faster_precision(checkpoint) if precision == "auto" else None
        bf16 = choice.bf16 if choice is not None else precision == "bfloat16"
        model = InProcessModel(checkpoint, text_encoder=TextEncoder(), bf16=bf16)
    except BaseException as error:  # report why, then exit
        conn.send(("failed", None, f"{type(error).__name__}: {error}"))
        return
    conn.send(("ready", choice))
    numbers = _CallNumbers(cancel_below)

    def generate(number, prompt, clip, options):
        return model._generate(prompt, clip, lambda: numbers.cancelled(number), options)

    handlers = {"generate": generate, "encode_image": model.encode_image}
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if request[0] == "close":
            return
        started = time.perf_counter()
        try:
            result = handlers[request[0]](*request[1:])
            reply = ("ok", result)
        except Exception as error:
            try:
                reply = ("error", _picklable(error), f"{type(error).__name__}: {error}")
            except Exception:
                reply = ("error", None, traceback.format_exc(limit=3))
        log.debug("%s took %.3f s", request[0], time.perf_counter() - started)
        try:
            conn.send(reply)
        except (EOFError, OSError, BrokenPipeError):
            return


class _CallNumbers:
    """Numbered generate() calls and a bar below which they are cancelled. The bar lives in
    shared memory for ModelProcess, so the child sees a cancel while it samples."""

    def __init__(self, cancel_below=None):
        self.cancel_below = cancel_below if cancel_below is not None else _Box()
        self._next = 0
        self._lock = threading.Lock()

    def next(self) -> int:
        with self._lock:
            self._next += 1
            return self._next

    def cancel_all(self) -> None:
        with self._lock:
            self.cancel_below.value = self._next + 1

    def cancelled(self, number: int) -> bool:
        return number < self.cancel_below.value


class _Box:
    value = 0


def _picklable(error: Exception) -> Exception | None:
    import pickle

    try:
        pickle.loads(pickle.dumps(error))
        return error
    except Exception:
        return None
