"""`egoprimo eval`: run `engine.evaluation.evaluate` and write what people read.

    OUT/report.md                  header, the paper's tables 1-3 ("mean [lo, hi]" cells),
                                   further metrics, per-skill breakdowns, plots, filmstrips
    OUT/results.json               every number (summaries, per-skill, per-sample, paper's)
    OUT/plots/metrics_TASK.png     metric bars per method with their 95 % intervals
    OUT/filmstrips/TASK_best.png   generated (top) vs ground truth (bottom) frames of the
    OUT/filmstrips/TASK_worst.png  first method's best and worst sample by MPJPE
"""

from __future__ import annotations

import json
import os
import shlex
from pathlib import Path

import numpy as np

from engine.evaluation import (
    ABLATION_COLUMNS,
    DEFAULT_METHOD,
    GROUND_TRUTH,
    METRIC,
    PAPER_COLUMNS,
    PAPER_TABLE1,
    PAPER_TABLE2,
    PAPER_TABLE3,
    TASK_TITLES,
    EvalConfig,
    EvaluationError,
    EvaluationResult,
    Method,
    Summary,
    evaluate,
    parse_method,
    parse_tasks,
    standings,
)
from engine.tasks import forecast_frames

FURTHER = {  # metrics shown under each task beside the paper's columns
    "recon": ("penetration", "object_accuracy", "object_error_m", "head_position_m", "head_velocity_m_per_s"),
    "gen": ("penetration", "r_precision_top1", "r_precision_top3", "diversity", "diversity_gt", "object_accuracy",
            "object_error_m"),
    "forecast": ("penetration", "object_accuracy", "object_error_m"),
}
SKILL_COLUMNS = ("mpjpe_m", "pa_mpjpe_m", "slide", "sem_sim", "object_accuracy")
PLOT_METRICS = ("mpjpe_m", "pa_mpjpe_m", "air_ratio", "slide", "sem_sim", "m_fid")
PAPER_NOTE = ("*Rows in italics are the paper's own numbers on real data (Nymeria, EgoExo4D) with its paper-scale "
              "model: context only, not comparable numerically with the rows measured here.*")


def eval_command(checkpoint: Path | None, data: Path, tasks: str, out: Path, quick: bool = False,
                 compare: list[str] | None = None, split: str = "test", steps: int = 50, samples: int | None = None,
                 seeds: int = 1, evaluator: Path | None = None, threads: int | None = None,
                 argv: list[str] | None = None, progress: bool = True) -> int:
    if threads:
        import torch

        torch.set_num_threads(threads)
    config = EvalConfig(tasks=parse_tasks(tasks), split=split, steps=steps, samples=samples, seeds=seeds, quick=quick)
    compared = [parse_method(spec) for spec in compare or []]
    if checkpoint is None:
        from engine.checkpoint import shipped_checkpoint_dir

        checkpoint = shipped_checkpoint_dir()
    if not Path(checkpoint).is_dir():
        raise EvaluationError(f"--checkpoint {checkpoint}: no such checkpoint folder")
    if not Path(data).exists():
        raise EvaluationError(f"--data {data}: no such dataset folder")
    methods = [*compared, Method(DEFAULT_METHOD, Path(checkpoint))]  # ours last, as in the paper's tables
    result = evaluate(methods, data, config, evaluator_dir=evaluator, progress=progress)
    command = "egoprimo " + " ".join(shlex.quote(a) for a in (argv or []))
    paths = write_report(result, Path(out), command, ours=DEFAULT_METHOD)
    for label, path in paths.items():
        print(f"{label}: {path}")
    return 0


# ----------------------------------------------------------------------------- cells


def cell(summary: Summary, key: str) -> str:
    if summary.mean is None:  # the header line says how to get an evaluator; results.json has the whole reason
        return "n/a (no evaluator)" if summary.missing.startswith("n/a (no evaluator") else summary.missing or "n/a"
    digits = METRIC[key].digits if key in METRIC else 3
    if summary.lo is None or summary.n < 2:
        return f"{summary.mean:.{digits}f}"
    return f"{summary.mean:.{digits}f} [{summary.lo:.{digits}f}, {summary.hi:.{digits}f}]"


def header(keys) -> str:
    return " | ".join(f"{METRIC[k].label if k in METRIC else 'Diversity (gt)'}{METRIC[k].arrow if k in METRIC else ''}"
                      for k in keys)


def _row(cells) -> str:
    return "| " + " | ".join(cells) + " |"


def _sep(n: int) -> str:
    return "|" + "---|" * n


def _paper_row(first: list[str], values, keys) -> str:
    digits = {k: METRIC[k].digits if k in METRIC else 3 for k in keys}
    return _row([f"*{c}*" for c in first] + [f"*{v:.{digits[k]}f}*" for k, v in zip(keys, values)])


def _rows_of(result: EvaluationResult, task: str) -> list[str]:
    return [*result.method_names, GROUND_TRUTH]


# ----------------------------------------------------------------------------- report


def write_report(result: EvaluationResult, out: Path, command: str, ours: str = DEFAULT_METHOD) -> dict[str, Path]:
    """report.md, results.json, plots/ and filmstrips/ under `out`; returns what was written."""
    out.mkdir(parents=True, exist_ok=True)
    cfg = result.config
    plots = {task: plot_task(result, task, out / "plots" / f"metrics_{task}.png") for task in cfg.tasks}
    strips = {}
    main = ours if ours in result.method_names else result.method_names[-1]
    for task in cfg.tasks:
        strips[task] = filmstrips(result, main, task, out / "filmstrips")
    data_name = Path(result.data_dir).name or str(result.data_dir)
    seen = ", ".join(f"{m.name} {forecast_frames(m.t_max)} of {m.t_max} frames ({forecast_frames(m.t_max) / 30:g} s)"
                     for m in result.methods)
    lines = [
        "# EgoPriMo evaluation", "",
        f"- command: `{command}`",
        *[f"- method **{m.name}**: `{m.checkpoint}` (step {m.step}; {m.architecture}, {m.parameters / 1e6:.1f} M "
          f"parameters, {m.objective}, sampler {m.sampler}, {m.steps} steps; trained on {m.data})"
          for m in result.methods],
        (f"- data: `{result.data_dir}`, split `{cfg.split}`, {len(result.clips)} clips"
        f"{' (--quick)' if cfg.quick else ''}; seeds {cfg.seeds}; sampling steps {cfg.effective_steps}"),
        f"- evaluator (M-FID, SemSim, R-precision, diversity): {result.evaluator}",
        f"- wall time: {result.wall_s:.1f} s",
        "",
        (f"Cells are `mean [lo, hi]`: the mean over samples and its {cfg.ci:.0%} percentile bootstrap interval "
        f"({cfg.resamples} resamples over samples, seed {cfg.bootstrap_seed}; M-FID and diversity are recomputed on "
        "each resample). ↓ lower is better, ↑ higher is better, →gt closest to the ground truth's. MPJPE, PA-MPJPE "
        "and object errors in m; Slide: EgoEgo foot sliding, weighted mm per 1/30 s frame; Air, Penetration: "
        "fractions of frames."),
        "",
        ("Frames measured: reconstruction and generation, the whole window; **forecasting, only the predicted "
        "frames after the first 2 s** (the first quarter of the model's window, which the task shows: 60 of 240 "
        f"frames; here {seen}). "
        f"Row *{GROUND_TRUTH}* is the data itself through the same metric code (MPJPE 0, SemSim 1): the floor "
        "of the physical metrics on this data."),
        "",
    ]
    lines += _table1(result, data_name, cfg)
    lines += _table2(result, cfg)
    lines += _table3(result, cfg)
    lines += _standings(result, main)
    lines += _per_skill(result, cfg)
    lines += ["## Plots", ""]
    for task, path in plots.items():
        if path is not None:
            lines += [f"![{TASK_TITLES[task]} metrics]({path.relative_to(out).as_posix()})", ""]
    lines += ["## Filmstrips", "",
              (f"{main}'s best and worst sample by MPJPE per task: generated (top row) vs ground truth (bottom row), "
              "frames evenly spaced over the measured frames, the same follow camera for both."), ""]
    for task, (best, worst) in strips.items():
        for label, item in (("best", best), ("worst", worst)):
            if item is not None:
                path, sample = item
                lines += [(f"**{TASK_TITLES[task]}, {label}**: `{sample.clip}` (seed {sample.seed}), MPJPE "
                          f"{sample.metrics['mpjpe_m']:.3f} m"), "",
                          f"![{task} {label}]({path.relative_to(out).as_posix()})", ""]
    if result.skipped:
        lines += ["## Skipped samples", "", _row(["Method", "Task", "Clip", "Why"]), _sep(4)]
        lines += [_row([s["method"], s["task"], s["clip"], s["reason"]]) for s in result.skipped]
        lines.append("")
    contacts = sum(len(c.contacts) for c in result.clips)
    sources = sorted({x.source for c in result.clips for x in c.contacts})
    lines += ["## Notes", "",
              (f"- Object-directed accuracy: {contacts} contacts in these clips (ground truth from: "
              f"{', '.join(sources) or 'none'}): an effector within 15 cm of the ground truth's contact point during "
              "the skill's labelled segment. Synthetic datasets recompose each clip's motion to read its contacts; "
              "other clips use the closest approach to the skill's target object (engine/evaluation.py)."),
              "- Prompts: each clip's narrations joined by \", then \"; models without a text stream ignore them.",
              "- Per-skill rows put a clip under every skill its labels name."]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    results = out / "results.json"
    payload = result.to_dict()
    payload["command"] = command
    payload["files"] = {"report": "report.md",
                        "plots": [p.relative_to(out).as_posix() for p in plots.values() if p is not None],
                        "filmstrips": [i[0].relative_to(out).as_posix() for pair in strips.values()
                                       for i in pair if i is not None]}
    results.write_text(json.dumps(payload, indent=1, allow_nan=False, default=_json_default))
    return {"report": report, "results": results, "plots": out / "plots", "filmstrips": out / "filmstrips"}


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, (Path, os.PathLike)):
        return str(x)
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(f"not JSON: {type(x)}")


def _table1(result: EvaluationResult, data_name: str, cfg: EvalConfig) -> list[str]:
    lines = ["## Table 1: Egocentric motion generation", ""]
    if "gen" not in cfg.tasks:
        return lines + ["Not run: add `gen` to --tasks.", ""]
    lines += [_row(["Dataset", "Method", header(PAPER_COLUMNS)]), _sep(2 + len(PAPER_COLUMNS))]
    for i, name in enumerate(_rows_of(result, "gen")):
        lines.append(_row([f"{data_name} ({cfg.split})" if i == 0 else "", name,
                           *[cell(result.summary(name, "gen", k), k) for k in PAPER_COLUMNS]]))
    for (dataset, method), values in PAPER_TABLE1.items():
        lines.append(_paper_row([f"{dataset} (paper)", method], values, PAPER_COLUMNS))
    lines += ["", PAPER_NOTE, ""]
    lines += _further(result, "gen", "Further generation metrics")
    return lines


def _further(result: EvaluationResult, task: str, title: str) -> list[str]:
    keys = FURTHER[task]
    lines = [f"**{title}**", "", _row(["Method", header(keys)]), _sep(1 + len(keys))]
    for name in _rows_of(result, task):
        lines.append(_row([name, *[cell(result.summary(name, task, k), k) for k in keys]]))
    if task == "gen" and result.r_precision_batch:
        lines += ["", (f"R-precision ranks each prompt against batches of {result.r_precision_batch} motions "
                      "(HumanML3D uses 32; chance is k / batch).")]
    return lines + [""]


def _table2(result: EvaluationResult, cfg: EvalConfig) -> list[str]:
    lines = ["## Table 2: Unified task evaluation", "",
             _row(["Task", "Method", header(PAPER_COLUMNS)]), _sep(2 + len(PAPER_COLUMNS))]
    for task in cfg.tasks:
        for i, name in enumerate(_rows_of(result, task)):
            lines.append(_row([TASK_TITLES[task] if i == 0 else "", name,
                               *[cell(result.summary(name, task, k), k) for k in PAPER_COLUMNS]]))
    for (task, method), values in PAPER_TABLE2.items():
        if task in cfg.tasks:
            lines.append(_paper_row([f"{TASK_TITLES[task]} (paper, Nymeria)", method], values, PAPER_COLUMNS))
    lines += ["", PAPER_NOTE, ""]
    for task in cfg.tasks:
        if task != "gen":  # generation's are under table 1
            lines += _further(result, task, f"Further {TASK_TITLES[task].lower()} metrics")
    return lines


def _table3(result: EvaluationResult, cfg: EvalConfig) -> list[str]:
    lines = ["## Table 3: Ablation on training recipe and fusion architecture", ""]
    task = "gen" if "gen" in cfg.tasks else cfg.tasks[0]
    ours = [m for m in result.methods if m.objective == "flow_matching"]  # our architecture's variants
    if task != "gen":
        lines += [f"Generation was not run: measured under {TASK_TITLES[task].lower()} instead.", ""]
    lines += [_row(["Method", "Architecture", "Data / Recipe", header(ABLATION_COLUMNS)]),
              _sep(3 + len(ABLATION_COLUMNS))]
    for m in ours:
        lines.append(_row([m.name, m.architecture, m.data,
                           *[cell(result.summary(m.name, task, k), k) for k in ABLATION_COLUMNS]]))
    for (arch, recipe), values in PAPER_TABLE3.items():
        lines.append(_paper_row(["EgoPriMo (paper)", arch, recipe], values, ABLATION_COLUMNS))
    lines += ["", "Rows: the flow-matching checkpoints (ours and its ablations; DDPM baselines are in tables 1-2). "
                  + PAPER_NOTE, ""]
    return lines


def _standings(result: EvaluationResult, ours: str) -> list[str]:
    """Per task and other method: how many metrics `ours` is ahead on, tied, behind, and which."""
    others = [n for n in result.method_names if n != ours]
    if not others:
        return []
    lines = [f"## {ours} against each other method", "",
             (f"On the means of every metric above (tables 1-2 and the further metrics; tied: the same number as "
              f"printed). Behind: {ours}'s number vs the other's, * where the two 95 % intervals overlap (the "
              "difference may be the clips' noise)."), "",
             _row(["Task", "Against", "Ahead", "Tied", "Behind on"]), _sep(5)]
    found = standings(result, ours, tuple(dict.fromkeys(PAPER_COLUMNS + tuple(k for v in FURTHER.values() for k in v))))
    for task in result.config.tasks:
        for i, other in enumerate(others):
            mine = [s for s in found if s.task == task and s.other == other]
            behind = [s for s in mine if s.verdict == "behind"]
            digits = {s.metric: METRIC[s.metric].digits for s in behind}
            listed = ", ".join(f"{METRIC[s.metric].label} {s.ours:.{digits[s.metric]}f} vs {s.theirs:.{digits[s.metric]}f}"
                               f"{'*' if s.overlap else ''}" for s in behind) or "nothing"
            lines.append(_row([TASK_TITLES[task] if i == 0 else "", other,
                               str(sum(s.verdict == "ahead" for s in mine)), str(sum(s.verdict == "tied" for s in mine)),
                               listed]))
    return lines + [""]


def _per_skill(result: EvaluationResult, cfg: EvalConfig) -> list[str]:
    lines = ["## Per-skill breakdown", ""]
    for task in cfg.tasks:
        skills = sorted({s for name in result.method_names for s in result.per_skill.get(name, {}).get(task, {})})
        if not skills:
            continue
        lines += [f"**{TASK_TITLES[task]}**", "",
                  _row(["Skill", "Clips", "Method", header(SKILL_COLUMNS)]), _sep(3 + len(SKILL_COLUMNS))]
        for skill in skills:
            n_clips = sum(skill in c.skills for c in result.clips)
            for i, name in enumerate(result.method_names):
                values = result.per_skill.get(name, {}).get(task, {}).get(skill, {})
                lines.append(_row([skill if i == 0 else "", str(n_clips) if i == 0 else "", name,
                                   *[cell(values.get(k, Summary(None, missing="n/a")), k) for k in SKILL_COLUMNS]]))
        lines.append("")
    return lines


# ----------------------------------------------------------------------------- plots


def plot_task(result: EvaluationResult, task: str, path: Path) -> Path | None:
    """Bars per method (and the ground truth) for each metric with a number, 95 % error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in PLOT_METRICS if any(result.summary(n, task, k).mean is not None
                                           for n in result.method_names)]
    if not keys:
        return None
    names = [*result.method_names, GROUND_TRUTH]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = plt.subplots(1, len(keys), figsize=(2.6 * len(keys), 3.2), squeeze=False)
    for ax, key in zip(axes[0], keys):
        for i, name in enumerate(names):
            s = result.summary(name, task, key)
            if s.mean is None:
                continue
            err = [[max(s.mean - (s.lo if s.lo is not None else s.mean), 0)],
                   [max((s.hi if s.hi is not None else s.mean) - s.mean, 0)]]
            ax.bar(i, s.mean, yerr=err, capsize=4, color=colours[i % len(colours)],
                   hatch="//" if name == GROUND_TRUTH else None, alpha=0.6 if name == GROUND_TRUTH else 1.0)
        spec = METRIC[key]
        ax.set_title(f"{spec.label} {spec.arrow}" + (f" ({spec.unit})" if spec.unit else ""), fontsize=9)
        ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
        ax.tick_params(axis="y", labelsize=8)
    fig.suptitle(f"{TASK_TITLES[task]}: mean and {result.config.ci:.0%} bootstrap interval", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- filmstrips


def filmstrips(result: EvaluationResult, method: str, task: str, folder: Path, n_frames: int | None = None):
    """((best path, sample), (worst path, sample)) of `method` on `task` by MPJPE, or Nones."""
    chosen = [s for s in result.samples if s.method == method and s.task == task and s.pred_pose_aa is not None]
    if not chosen:
        return None, None
    chosen.sort(key=lambda s: s.metrics["mpjpe_m"])
    n_frames = n_frames or (4 if result.config.quick else 6)
    clips = {c.name: c for c in result.clips}
    out = []
    for label, sample in (("best", chosen[0]), ("worst", chosen[-1])):
        path = folder / f"{task}_{label}.png"
        render_filmstrip(clips[sample.clip].clip, sample.pred_pose_aa, sample.pred_trans, sample.first_frame,
                         sample.n_frames, path, n_frames, size=(160, 120) if result.config.quick else (240, 180),
                         title=f"{method} {TASK_TITLES[task].lower()} {label}: {sample.clip}, MPJPE "
                               f"{sample.metrics['mpjpe_m']:.3f} m")
        out.append((path, sample))
    return tuple(out)


def render_filmstrip(clip, pred_pose_aa: np.ndarray, pred_trans: np.ndarray, first: int, stop: int, path: Path,
                     n_frames: int = 6, size: tuple[int, int] = (240, 180), title: str = "") -> Path:
    """A PNG: `n_frames` frames evenly spaced in [first, stop), generated (top) over ground
    truth (bottom), rendered in the clip's scene by the renderer of `egoprimo data show`."""
    import cv2

    from app.render import BG, TEXT, _put, clip_scene
    from engine.synth.render import EgoRenderer, follow_camera_poses

    w, h = size
    scene, _ = clip_scene(clip)
    gt_pose, gt_trans = clip.pose_aa[:stop].astype(np.float64), clip.trans[:stop].astype(np.float64)
    idx = np.unique(np.linspace(first, stop - 1, n_frames).round().astype(int))
    camera = follow_camera_poses(gt_pose, gt_trans, scene.room, height_m=2.5)[idx]
    with EgoRenderer(scene, max_size=(w, h)) as renderer:
        rows = [renderer.render_third_person(pred_pose_aa[:stop].astype(np.float64), pred_trans[:stop].astype(np.float64),
                                             idx, w, h, camera_pose=camera),
                renderer.render_third_person(gt_pose, gt_trans, idx, w, h, camera_pose=camera)]
    label_w, title_h = 110, 26
    image = np.full((title_h + 2 * h, label_w + len(idx) * w, 3), BG, np.uint8)
    _put(image, title, (8, 18), 0.5)
    for r, (name, frames) in enumerate(zip(("generated", "ground truth"), rows)):
        y = title_h + r * h
        _put(image, name, (8, y + h // 2), 0.5)
        for c, (t, frame) in enumerate(zip(idx, frames)):
            x = label_w + c * w
            image[y:y + h, x:x + w] = frame[:, :, ::-1]  # RGB -> BGR
            if r == 0:
                _put(image, f"{t / clip.fps:.1f} s", (x + 6, y + 16), 0.45, TEXT)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise RuntimeError(f"OpenCV could not write {path}")
    return path
