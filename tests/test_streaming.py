"""engine/streaming.py on the shipped checkpoint: prompts, re-plans, continuity, hold, errors."""

import math
import time

import numpy as np
import pytest
import torch

from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
from engine.encoders import TextEncoder
from engine.model_process import InProcessModel
from engine.streaming import (EgoBuffer, PromptError, StreamConfig, StreamError, StreamingEngine,
                              check_prompt)

SHOULDER_R, WRIST_R, SHOULDER_L, WRIST_L = 17, 21, 16, 20


@pytest.fixture(scope="module")
def text_encoder():
    return TextEncoder()


def _engine(text_encoder, checkpoint=None, **config):
    model = InProcessModel(checkpoint or load_checkpoint(shipped_checkpoint_dir()), text_encoder=text_encoder)
    return StreamingEngine(model, StreamConfig(**config))


def _run_clock(engine, t0_s, t1_s, step_s=1 / 30, wait_plans=True):
    """Advance the clock like a control loop, letting the planner finish each re-plan it starts."""
    joints = []
    t = t0_s
    while t < t1_s:
        before = engine.status().replans
        engine.advance(t)
        if wait_plans and engine.replan_due:
            engine.wait_for_plan(before, timeout_s=30)
        joints.append(engine.joints_at(t))
        t += step_s
    return np.array(joints)


def _prompt_and_wait(engine, text, t_s):
    """Send a prompt at clock t_s; (the prompt as the engine took it, the next plan)."""
    before = engine.status().replans
    cleaned = engine.prompt(text)
    engine.advance(t_s)
    return cleaned, engine.wait_for_plan(before, timeout_s=30)


def test_check_prompt_messages():
    assert check_prompt("  wave   your right hand ", 100) == "wave your right hand"
    with pytest.raises(PromptError, match="empty prompt"):
        check_prompt("   ", 100)
    with pytest.raises(PromptError, match="prompt too long: 101 characters, the limit is 100"):
        check_prompt("x" * 101, 100)
    with pytest.raises(PromptError, match="control characters"):
        check_prompt("wave\x07", 100)
    with pytest.raises(PromptError, match="a prompt is text, got bytes"):
        check_prompt(b"wave", 100)


def test_config_is_checked():
    with pytest.raises(StreamError, match="replan_every_s must be > 0"):
        StreamConfig(replan_every_s=0)
    with pytest.raises(StreamError, match="buffer_s must hold"):
        StreamConfig(buffer_s=1.0)
    with pytest.raises(StreamError, match="forecast_window_s must cover the 2 s shown"):
        StreamConfig(forecast_window_s=2.5)


def test_a_prompt_changes_the_motion_within_one_replan(text_encoder):
    with _engine(text_encoder) as engine:
        first = engine.start(0.0)
        assert first.task == "gen" and first.prompt == "stand still"
        _run_clock(engine, 0.0, 1.0)
        standing = engine.joints_at(1.0)
        assert standing[WRIST_R, 2] < standing[SHOULDER_R, 2]
        cleaned, plan = _prompt_and_wait(engine, "raise both hands", 1.0)
        assert cleaned == "raise both hands"
        assert plan.prompt == "raise both hands" and plan.task == "gen"  # the very next plan answers it
        assert engine.status().prompt_to_motion_s > 0
        joints = _run_clock(engine, 1.0, 4.0)
        up = (joints[:, WRIST_R, 2] > joints[:, SHOULDER_R, 2]) & (joints[:, WRIST_L, 2] > joints[:, SHOULDER_L, 2])
        assert up.sum() >= 15, f"both wrists over the shoulders for only {up.sum()} of {len(up)} frames"


def test_a_new_prompt_cancels_the_forecast_it_makes_stale(text_encoder):
    with _engine(text_encoder) as engine:
        engine.start(0.0)
        _run_clock(engine, 0.0, 2.1)  # past the first forecast
        engine.set_steps(80)  # a slow forecast under the idle prompt: seconds of sampling
        engine.advance(2.6)
        time.sleep(1.0)
        engine.set_steps(5)
        _, plan = _prompt_and_wait(engine, "raise both hands", 2.6)
        assert plan.prompt == "raise both hands" and plan.task == "gen"
        assert engine.status().cancelled >= 1  # the idle forecast was dropped in flight, not finished


def test_a_plan_answering_a_prompt_finishes_and_the_latest_prompt_follows(text_encoder):
    """A flood of prompts: the plan in flight for one is installed (never cancelled by the next),
    and the latest prompt is planned right after it, so plans keep arriving and the last one wins."""
    with _engine(text_encoder) as engine:
        installed = []
        engine.plan_listeners.append(installed.append)
        engine.start(0.0)
        _run_clock(engine, 0.0, 0.5)
        engine.set_steps(40)  # a slow answer, so the next prompts come while it is in flight
        engine.prompt("walk forward")
        engine.advance(0.5)
        time.sleep(0.3)
        engine.set_steps(5)
        for text in ("squat down", "wave your right hand", "raise both hands"):
            engine.prompt(text)
        assert engine.wait_idle(60)
        answers = [(plan.prompt, plan.task) for plan in installed[1:]]
        assert answers == [("walk forward", "gen"), ("raise both hands", "gen")], answers
        assert engine.status().cancelled == 0 and engine.status().prompt == "raise both hands"


def test_replans_continue_without_jumps(text_encoder):
    plans = []
    with _engine(text_encoder) as engine:
        engine.plan_listeners.append(plans.append)
        engine.start(0.0)
        _prompt_and_wait(engine, "walk forward", 0.0)
        joints = _run_clock(engine, 0.0, 6.0)
        status = engine.status()
    assert status.replans >= 6  # the walk's generation, then forecasts every 0.5 s
    step = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(axis=1)  # (T-1,) fastest joint per frame, m
    # 0.2 m in a frame is 6 m/s: the synthetic world's walks reach 0.16 m (a swinging foot)
    assert step.max() < 0.2, f"a joint jumped {step.max():.3f} m in one frame at t={step.argmax() / 30:.2f} s"
    # where a forecast takes over, the pelvis goes on at a walk's pace: a forecast whose first frame
    # lands off the executed past (0.45-0.85 m before engine.generate.root_continued) moves it faster
    switches = [p.requested_s for p in plans if p.task == "forecast" and p.requested_s < 5.5]
    assert len(switches) >= 5
    for t_s in switches:
        k = int(round(t_s * 30))
        moved = np.linalg.norm(joints[k + 8, 0, :2] - joints[k, 0, :2])  # over the 0.25 s blend + a frame
        assert moved < 0.3, f"the pelvis moved {moved:.2f} m in 0.27 s where the forecast of t={t_s:.2f} s took over"
    assert joints[-1, 0, 0] - joints[0, 0, 0] > 1.0  # and it does walk forward (+x)


def test_hold_keeps_the_pose_until_the_next_prompt(text_encoder):
    with _engine(text_encoder) as engine:
        engine.start(0.0)
        _run_clock(engine, 0.0, 1.5)
        engine.hold()
        held = _run_clock(engine, 1.5, 3.5, wait_plans=False)
        assert engine.status().holding
        assert np.abs(held[-1] - held[int(0.5 * 30)]).max() < 1e-9  # after the blend: not a joint moves
        assert _prompt_and_wait(engine, "squat down", 3.5)[1].prompt == "squat down"
        assert not engine.status().holding


def test_non_finite_model_output_is_reported_and_the_plan_goes_on(text_encoder):
    checkpoint = load_checkpoint(shipped_checkpoint_dir())
    errors = []
    with _engine(text_encoder, checkpoint) as engine:
        engine.error_listeners.append(errors.append)
        engine.start(0.0)
        _run_clock(engine, 0.0, 1.0)
        plan = engine.plan
        with torch.no_grad():  # a broken model: a real network whose output layer is NaN
            for p in checkpoint.model.parameters():
                p.fill_(float("nan"))
        engine.prompt("wave your right hand")
        engine.advance(1.0)
        deadline = 0
        while not errors and deadline < 300:
            engine.wait_for_plan(plan.index + 10, timeout_s=0.1)
            deadline += 1
        assert errors and "re-plan failed, the previous plan goes on" in errors[0] and "non-finite" in errors[0]
        assert engine.plan.index == plan.index  # the motion goes on with the last good plan
        assert np.isfinite(engine.joints_at(2.0)).all()
        assert engine.status().errors >= 1


def test_ego_buffer_encodes_each_frame_once_and_keeps_its_span():
    calls = []
    model = InProcessModel(load_checkpoint(shipped_checkpoint_dir()))

    def counting(image):  # counts calls to the real encoder
        calls.append(1)
        return model.encode_image(image)

    buffer = EgoBuffer(2.0, counting)
    try:
        rng = np.random.default_rng(0)
        for k in range(30):
            buffer.push_frame(k / 10, rng.integers(0, 255, (64, 64, 3), dtype=np.uint8))
            buffer.push_head(k / 10, np.array([0, 0, 1.5, 1, 0, 0, 0.0]))
        assert buffer.wait_idle(60)
        times, feats = buffer.frames_between(0.0, 10.0)
        assert sum(calls) + buffer.dropped == 30
        assert feats.shape[1] == 1280 and times.min() >= 2.9 - 2.0 - 1e-6  # older frames left the buffer
        heads = buffer.heads_at(np.array([2.0, 2.5, 2.9]))
        assert heads.shape == (3, 7)
        assert buffer.heads_at(np.array([0.0])) is None  # not covered any more
        with pytest.raises(StreamError, match=r"\(H, W, 3\) uint8"):
            buffer.push_frame(0.0, np.zeros((4, 4), np.float32))
        with pytest.raises(StreamError, match="7 finite numbers"):
            buffer.push_head(0.0, np.array([0, 0, math.nan, 1, 0, 0, 0]))
        with pytest.raises(StreamError, match="beyond 100 m of the origin"):
            buffer.push_head(3.0, np.array([1e308, 0, 1.5, 1, 0, 0, 0]))
        with pytest.raises(StreamError, match="must be a unit one, got norm 2"):
            buffer.push_head(3.0, np.array([0, 0, 1.5, 2, 0, 0, 0]))
        # frames come in time order: one at or before the last is refused (a re-plan needs increasing times)
        with pytest.raises(StreamError, match=r"frame at t=2.900 s comes after the last one \(t=2.900 s\)"):
            buffer.push_frame(2.9, np.zeros((64, 64, 3), np.uint8))
    finally:
        buffer.close()


def test_forecasts_go_on_from_where_the_body_really_is(text_encoder):
    """A body that stays where it stood while the plan walks ("walk forward", the live robot
    walking slower): with body_root given, the executed past is the plan's posture there, and
    each forecast starts from it, not from where the plan had walked to."""
    from engine.motion import body_root

    with _engine(text_encoder) as engine:
        engine.start(0.0)
        still = body_root(*engine.pose_at(0.0))
        _prompt_and_wait(engine, "walk forward", 0.0)
        plans, t = [], 0.0
        engine.plan_listeners.append(plans.append)
        while t < 5.0:
            before = engine.status().replans
            engine.advance(t, body_root=still)
            if engine.replan_due:
                engine.wait_for_plan(before, timeout_s=30)
            t += 1 / 30
        forecasts = [p for p in plans if p.task == "forecast"]
        assert len(forecasts) >= 3
        for plan in forecasts:  # its first frame stands where the body stood, not metres ahead
            x, y, _ = body_root(*engine_frame(plan, plan.requested_s))
            assert math.hypot(x - still[0], y - still[1]) < 0.3, (plan.requested_s, x - still[0], y - still[1])
        walked = body_root(*engine_frame(plans[-1], plans[-1].requested_s + 2.0))
        assert walked[0] - still[0] > 0.3  # ... and from there it walks on


def engine_frame(plan, t_s):
    i = plan.frame_index(t_s)
    return plan.pose_aa[i], plan.trans[i]
