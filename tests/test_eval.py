"""egoprimo eval: bootstrap intervals, the metrics of a perfect model, and an end-to-end
--quick run on a tiny synthetic dataset with tiny checkpoints and a tiny evaluator."""

import json
import math

import numpy as np
import pytest

from app.cli import main
from engine import metrics as M
from engine.batching import DataSource
from engine.data.dataset import build_manifest, write_manifest
from engine.evaluation import (
    GROUND_TRUTH,
    EvalConfig,
    EvaluationError,
    Method,
    bootstrap_ci,
    fast_m_fid,
    find_contacts,
    load_eval_clips,
    parse_method,
    parse_tasks,
    r_precision_hits,
    sample_metrics,
)
from engine.evaluator import train_evaluator
from engine.model import ModelConfig
from engine.synth.world import SynthConfig, synthesize_dataset
from engine.train import TrainConfig, train

SYNTH = SynthConfig(n_frames=120, image_size=32, max_skills=2, stream_mix=(1.0, 0.0, 0.0))
TINY = ModelConfig(width=32, heads=2, n_triple_blocks=1, n_single_blocks=1, t_max=120, max_image_frames=40)


# ----------------------------------------------------------------------------- closed forms


def test_bootstrap_interval_contains_the_mean_and_shrinks_as_one_over_root_n():
    widths = {}
    for n in (100, 400):
        values = np.tile([0.0, 1.0], n // 2)  # mean 0.5, population std 0.5
        mean, lo, hi = bootstrap_ci(values, resamples=1000, seed=0)
        assert mean == 0.5 and lo < mean < hi
        half = 1.96 * 0.5 / math.sqrt(n)  # the normal interval the percentile bootstrap approaches
        assert (hi - lo) / 2 == pytest.approx(half, rel=0.15)
        widths[n] = hi - lo
    assert widths[400] == pytest.approx(widths[100] / 2, rel=0.2)
    assert bootstrap_ci(values, resamples=200, seed=3) == bootstrap_ci(values, resamples=200, seed=3)  # seeded
    point, lo, hi = bootstrap_ci(np.arange(10.0)[:, None], statistic=lambda r: float(r.max()), resamples=200)
    assert point == 9.0 and lo <= hi <= 9.0


def test_fast_m_fid_and_r_precision_hits_match_the_metrics_module():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(6, 16)), rng.normal(size=(5, 16)) + 0.3
    assert fast_m_fid(a, b) == pytest.approx(M.m_fid(a, b), rel=1e-6, abs=1e-9)
    text, motion = rng.normal(size=(70, 8)), rng.normal(size=(70, 8))
    for k in (1, 3):
        hits = r_precision_hits(text, motion, k, 32, seed=0)
        assert np.nanmean(hits) == pytest.approx(M.r_precision(text, motion, top_k=(k,), seed=0)[k])


def test_a_perfect_model_scores_mpjpe_0_and_semsim_1(evaluator, dataset):
    clip = load_eval_clips(dataset, "test", progress=False)[0]
    gt = clip.gt_joints
    values = sample_metrics(gt, gt, observed_head_xyz=gt[:, M.HEAD_JOINT], contacts=clip.contacts)
    assert values["mpjpe_m"] == 0.0 and values["pa_mpjpe_m"] < 1e-6
    assert values["head_position_m"] == 0.0 and values["head_velocity_m_per_s"] == 0.0
    if clip.contacts:
        assert values["object_accuracy"] == 1.0 and values["object_error_m"] == 0.0
    emb = evaluator.embed_motion([gt])
    assert M.sem_sim(emb, evaluator.embed_motion([gt])) == pytest.approx(1.0, abs=1e-6)


def test_contacts_of_the_synthetic_world_and_their_closest_approach_fallback(dataset):
    clips = load_eval_clips(dataset, "train", progress=False) + load_eval_clips(dataset, "test", progress=False)
    for c in clips:
        fallback = find_contacts(c.clip, c.gt_joints, None)
        assert all(x.source == "synth" for x in c.contacts)
        for x in fallback:
            assert x.source == "closest approach" and x.start <= x.frame < x.stop
            assert x.skill in [y.skill for y in c.contacts]  # the world's own contacts hold the same skills


def test_standings_say_ahead_tied_and_behind_with_the_direction_of_each_metric():
    from engine.evaluation import EvaluationResult, MethodInfo, Summary, standings

    def info(name):
        return MethodInfo(name, "", 0, "", "", "flow_matching", "euler", "", 240, 50, 1)

    summaries = {
        "ours": {"gen": {"mpjpe_m": Summary(0.10, 0.08, 0.12, 5), "sem_sim": Summary(0.70, 0.6, 0.8, 5),
                         "diversity": Summary(1.0, 0.9, 1.1, 5), "air_ratio": Summary(0.0001, 0.0, 0.0002, 5),
                         "m_fid": Summary(None, missing="n/a (no evaluator)")}},
        "theirs": {"gen": {"mpjpe_m": Summary(0.20, 0.18, 0.22, 5), "sem_sim": Summary(0.80, 0.75, 0.85, 5),
                           "diversity": Summary(1.3, 1.2, 1.4, 5), "air_ratio": Summary(0.0, 0.0, 0.0, 5),
                           "m_fid": Summary(0.5, 0.4, 0.6, 5)}},
        GROUND_TRUTH: {"gen": {"diversity": Summary(1.35, 1.3, 1.4, 5)}},
    }
    result = EvaluationResult(EvalConfig(tasks=("gen",)), "", [info("theirs"), info("ours")], [], [], summaries, {},
                              [], "", True, None)
    got = {s.metric: (s.verdict, s.overlap) for s in standings(result, "ours", ("mpjpe_m", "sem_sim", "diversity",
                                                                                 "air_ratio", "m_fid"))}
    # MPJPE lower is better; SemSim higher; diversity closest to the data's 1.35; 0.0001 prints as 0.000
    assert got == {"mpjpe_m": ("ahead", False), "sem_sim": ("behind", True), "diversity": ("behind", False),
                   "air_ratio": ("tied", True)}  # M-FID: no number of ours, left out


# ----------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    synthesize_dataset(root, 4, seed=3, config=SYNTH, progress=False)  # clip 0 reaches a table
    splits = {f"clip_{i:06d}.npz": "train" if i in (1, 3) else "test" for i in range(4)}
    write_manifest(build_manifest(root, splits=splits, progress=False).manifest)
    return root


@pytest.fixture(scope="module")
def checkpoints(dataset, tmp_path_factory):
    out = {}
    for name, cls, steps in (("triple", "TripleStreamDiT", 3), ("single", "SingleStreamConcatDiT", 2)):
        cfg = TrainConfig(data=(DataSource(str(dataset)),), preset="tiny", model_class=cls, model=TINY, steps=steps,
                          batch_size=2, lr=1e-3, log_every=1, ckpt_every=1000, ego_windows_only=name == "single",
                          cache_dir=str(tmp_path_factory.getbasetemp() / "cache"))
        out[name] = train(cfg, tmp_path_factory.mktemp(f"run_{name}"), progress=False).checkpoint
    return out


@pytest.fixture(scope="module")
def evaluator_dir(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluator")
    train_evaluator([dataset], out, steps=3, batch_size=2, preset="tiny", progress=False,
                    cache_dir=str(tmp_path_factory.getbasetemp() / "cache"))
    return out


@pytest.fixture(scope="module")
def evaluator(evaluator_dir):
    from engine.evaluator import load_evaluator

    return load_evaluator(evaluator_dir)


@pytest.fixture(scope="module")
def report(dataset, checkpoints, evaluator_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    argv = ["eval", "--checkpoint", str(checkpoints["triple"]), "--data", str(dataset), "--tasks",
            "recon,gen,forecast", "--out", str(out), "--quick", "--steps", "2", "--evaluator", str(evaluator_dir),
            "--compare", f"single-stream concat={checkpoints['single']}@3", "--threads", "1"]
    assert main(argv) == 0
    return out


def test_eval_quick_writes_the_report_with_the_three_tables(report):
    text = (report / "report.md").read_text()
    for title in ("Table 1: Egocentric motion generation", "Table 2: Unified task evaluation",
                  "Table 3: Ablation on training recipe and fusion architecture", "Per-skill breakdown"):
        assert f"## {title}" in text
    assert "| Dataset | Method | MPJPE↓ | PA-MPJPE↓ | Air↓ | M-FID↓ | SemSim↑ | Slide↓ |" in text
    assert "| Task | Method | MPJPE↓" in text and "| Method | Architecture | Data / Recipe | MPJPE↓" in text
    assert "EgoPriMo" in text and "single-stream concat" in text and "Single-stream concat" in text
    assert "(ego windows only)" in text  # the data recipe the single-stream one was trained on (table 3)
    assert "## EgoPriMo against each other method" in text and "| Reconstruction | single-stream concat |" in text
    assert "sampler euler, 3 steps" in text and "sampler euler, 2 steps" in text  # @3 beside --steps 2
    assert " M parameters, flow_matching" in text
    assert "not comparable" in text and "*1.040*" in text  # the paper's numbers, labelled
    assert "after the first 2 s" in text and "egoprimo eval" in text
    assert "reach_table" in text  # the per-skill table names the synthetic skills
    assert " [" in text  # mean [lo, hi] cells
    for png in ("plots/metrics_recon.png", "plots/metrics_gen.png", "plots/metrics_forecast.png",
                "filmstrips/gen_best.png", "filmstrips/gen_worst.png", "filmstrips/forecast_best.png"):
        assert (report / png).stat().st_size > 1000
        assert f"]({png})" in text


def test_eval_results_json_holds_finite_numbers(report):
    results = json.loads((report / "results.json").read_text())
    assert [m["name"] for m in results["methods"]] == ["single-stream concat", "EgoPriMo"]
    assert results["config"]["steps_used"] == 2 and results["config"]["split"] == "test"
    assert [m["steps"] for m in results["methods"]] == [3, 2]
    assert all(m["parameters"] > 1000 for m in results["methods"])
    numbers = []
    for tasks in results["summaries"].values():
        for task, table in tasks.items():
            for key, s in table.items():
                if s["mean"] is not None:
                    numbers += [s["mean"], s["lo"], s["hi"]]
                    assert s["lo"] <= s["mean"] + 1e-9 or key in ("m_fid", "diversity", "diversity_gt")
    assert numbers and all(math.isfinite(x) for x in numbers)
    for name in ("EgoPriMo", "single-stream concat"):
        for task in ("recon", "gen", "forecast"):
            for key in ("mpjpe_m", "pa_mpjpe_m", "air_ratio", "slide", "sem_sim", "m_fid"):
                assert results["summaries"][name][task][key]["mean"] is not None, (name, task, key)
    gt = results["summaries"][GROUND_TRUTH]["gen"]
    assert gt["mpjpe_m"]["mean"] == 0.0 and gt["sem_sim"]["mean"] == pytest.approx(1.0, abs=1e-6)
    assert results["summaries"]["EgoPriMo"]["recon"]["head_position_m"]["mean"] is not None
    forecast = [s for s in results["samples"] if s["task"] == "forecast"]
    assert forecast and all(s["first_frame"] == 30 for s in forecast)  # a quarter of t_max = 120
    assert "reach_table" in results["per_skill"]["EgoPriMo"]["gen"]


# ----------------------------------------------------------------------------- errors


def test_bad_arguments_raise_typed_errors_with_their_messages(tmp_path, dataset):
    with pytest.raises(EvaluationError, match="expected NAME=CHECKPOINT"):
        parse_method("UniEgoMotion")
    with pytest.raises(EvaluationError, match="no checkpoint folder"):
        parse_method(f"UniEgoMotion={tmp_path / 'nope'}")
    with pytest.raises(EvaluationError, match="the steps after '@'"):
        parse_method(f"UniEgoMotion={tmp_path}@many")
    assert parse_method(f"UEM 1000={tmp_path}@1000") == Method("UEM 1000", tmp_path, 1000)
    assert parse_method(f"UEM={tmp_path}").steps is None
    assert EvalConfig(steps=50).steps_for(1000) == 1000 and EvalConfig(steps=50, quick=True).steps_for(1000) == 10
    with pytest.raises(EvaluationError, match="unknown task 'dance'"):
        parse_tasks("gen,dance")
    with pytest.raises(EvaluationError, match="--split"):
        EvalConfig(split="holdout")
    with pytest.raises(EvaluationError, match="no such dataset folder"):
        load_eval_clips(tmp_path / "missing")
    with pytest.raises(EgoPriMoErrorType(), match="no manifest"):
        load_eval_clips(tmp_path)
    with pytest.raises(EvaluationError, match="the 'val' split is empty"):
        load_eval_clips(dataset, "val")


def EgoPriMoErrorType():
    from engine.errors import EgoPriMoError

    return EgoPriMoError


@pytest.mark.parametrize("extra, message", [
    (["--tasks", "gen,jump"], "unknown task 'jump'"),
    (["--compare", "baseline"], "expected NAME=CHECKPOINT"),
    (["--compare", "b=/no/such/ckpt"], "no checkpoint folder"),
])
def test_the_cli_prints_one_line_errors_and_exits_1(extra, message, tmp_path, dataset, capsys):
    assert main(["eval", "--checkpoint", str(tmp_path), "--data", str(dataset), "--out", str(tmp_path / "o"),
                 *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and err.startswith("egoprimo eval:") and len(err.splitlines()) == 1


def test_the_cli_names_a_missing_dataset_and_an_empty_split(tmp_path, dataset, checkpoints, capsys):
    assert main(["eval", "--checkpoint", str(checkpoints["triple"]), "--data", str(tmp_path / "none"), "--out",
                 str(tmp_path / "o")]) == 1
    assert "no such dataset folder" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(checkpoints["triple"]), "--data", str(dataset), "--split", "val",
                 "--out", str(tmp_path / "o")]) == 1
    assert "the 'val' split is empty" in capsys.readouterr().err
