"""engine/model_process.py: the model in its own process gives what it gives in-process,
refuses bad requests with the same errors, and survives its child being killed."""

import os
import signal
import threading
import time

import numpy as np
import pytest

from engine.checkpoint import CheckpointError, load_checkpoint, shipped_checkpoint_dir
from engine.generate import GenerateError, GenerationCancelled
from engine.model_process import InProcessModel, ModelProcess, ModelProcessError

OPTIONS = dict(task="gen", steps=2, sampler="euler", seed=3, guidance=2.5, duration_s=2.0)


@pytest.fixture(scope="module")
def child():
    model = ModelProcess(shipped_checkpoint_dir(), precision="float32")  # to compare with float32 here
    yield model
    model.close()


def test_the_child_generates_and_encodes_what_this_process_does(child):
    local = InProcessModel(load_checkpoint(shipped_checkpoint_dir()))
    a = child.generate("wave your right hand", None, **OPTIONS)
    b = local.generate("wave your right hand", None, **OPTIONS)
    assert a.n_frames == 60 and np.allclose(a.pose_aa, b.pose_aa, atol=1e-4)
    image = np.random.default_rng(0).integers(0, 255, (128, 128, 3), dtype=np.uint8)
    fa, fb = child.encode_image(image), local.encode_image(image)
    assert fa.shape == (1280,) and np.allclose(fa, fb, atol=1e-4)
    assert child.model_config.t_max == local.model_config.t_max == 240


def test_a_refused_request_raises_the_same_error_and_the_child_goes_on(child):
    with pytest.raises(GenerateError, match="--steps must be an integer >= 1"):
        child.generate("wave", None, **{**OPTIONS, "steps": 0})
    assert child.generate("wave", None, **OPTIONS).n_frames == 60


def test_a_killed_child_is_reported_and_replaced(child):
    os.kill(child.pid, signal.SIGKILL)
    with pytest.raises(ModelProcessError, match="died during generate .*exit code -9"):
        child.generate("wave", None, **OPTIONS)
    assert child.generate("wave", None, **OPTIONS).n_frames == 60  # a fresh child
    assert child.pid is not None


def test_a_bad_checkpoint_folder_fails_before_any_process(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint folder"):
        ModelProcess(tmp_path / "nowhere")


@pytest.mark.parametrize("where", ["child", "in-process"])
def test_cancel_stops_a_generation_in_flight_and_not_the_next(child, where):
    model = child if where == "child" else InProcessModel(load_checkpoint(shipped_checkpoint_dir()))
    outcome = {}

    def slow():  # 100 steps of 8 s: seconds of sampling
        try:
            outcome["clip"] = model.generate("walk forward", None, **{**OPTIONS, "steps": 100, "duration_s": 8.0})
        except GenerationCancelled as error:
            outcome["error"] = error

    worker = threading.Thread(target=slow)
    worker.start()
    time.sleep(1.5)  # well into the sampling (loading the text encoder included)
    model.cancel()
    worker.join(timeout=60)
    assert "error" in outcome and "cancelled" in str(outcome["error"])
    assert model.generate("wave", None, **OPTIONS).n_frames == 60  # called after the cancel: it runs


def test_bf16_autocast_moves_the_motion_millimetres_not_more():
    from engine import skeleton as sk

    checkpoint = load_checkpoint(shipped_checkpoint_dir())
    options = {**OPTIONS, "steps": 5, "duration_s": 3.0}
    a = InProcessModel(checkpoint).generate("squat down", None, **options)
    b = InProcessModel(checkpoint, bf16=True).generate("squat down", None, **options)
    c = InProcessModel(checkpoint).generate("squat down", None, **{**options, "seed": 99})
    joints = [sk.joints_from_pose(clip.pose_aa, clip.trans) for clip in (a, b, c)]
    bf16_mm = 1e3 * np.linalg.norm(joints[0] - joints[1], axis=-1).mean()
    seed_mm = 1e3 * np.linalg.norm(joints[0] - joints[2], axis=-1).mean()
    assert 0 < bf16_mm < 15 and seed_mm > 5 * bf16_mm, (bf16_mm, seed_mm)
    with pytest.raises(ModelProcessError, match="precision must be one of auto, float32, bfloat16"):
        ModelProcess(shipped_checkpoint_dir(), precision="fp8")


def test_a_closed_model_process_refuses_calls_and_starts_nothing():
    model = ModelProcess(shipped_checkpoint_dir())  # precision "auto": the child times both and keeps the faster
    choice = model.precision_choice
    assert choice is not None and choice.float32_ms > 0 and choice.bfloat16_ms > 0
    assert choice.bf16 == (choice.bfloat16_ms < choice.float32_ms) == model.bf16
    assert model.precision == ("bfloat16" if choice.bf16 else "float32")
    pid = model.pid
    model.close()
    assert model.pid is None and not os.path.exists(f"/proc/{pid}")  # ended and reaped
    with pytest.raises(ModelProcessError, match=r"generate after close\(\)"):
        model.generate("wave", None, **OPTIONS)
    assert model.pid is None
