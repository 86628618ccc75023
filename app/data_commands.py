"""`egoprimo data import | check | show`: thin wrappers over engine.data."""

from __future__ import annotations

from pathlib import Path

from engine.data.dataset import check_dataset, write_manifest


def synth(out: Path, n_clips: int, seed: int, workers: int, overwrite: bool, skills: str | None = None,
          stream_mix: str = "0.7,0.15,0.15") -> int:
    """Make the synthetic egocentric dataset; print the rate and where it is."""
    import time

    from engine.synth.world import SynthConfig, synthesize_dataset

    if n_clips < 1 or workers < 1:
        print(f"egoprimo data synth: --clips and --workers must be >= 1, got {n_clips} and {workers}")
        return 1
    start = time.perf_counter()
    try:
        try:
            shares = tuple(float(v) for v in stream_mix.split(","))
        except ValueError:
            shares = ()
        if len(shares) != 3 or min(shares) < 0:
            raise ValueError(f"--stream-mix {stream_mix!r}: give three shares >= 0 (full, text only, ego only) "
                             f"that sum to 1, e.g. 0.7,0.15,0.15")
        config = SynthConfig(skills=None if skills is None else tuple(s.strip() for s in skills.split(",") if s.strip()),
                             stream_mix=shares)
        manifest, errors = synthesize_dataset(out, n_clips, seed=seed, workers=workers, overwrite=overwrite,
                                              config=config)
    except ValueError as exc:
        print(f"egoprimo data synth: {exc}")
        return 1
    elapsed = time.perf_counter() - start
    print(f"made {n_clips} clips in {elapsed:.1f} s ({60 * n_clips / elapsed:.1f} clips/min, {workers} workers)")
    print(f"manifest: {manifest}")
    for line in errors:
        print(f"  refused: {line}")
    return 1 if errors else 0


def import_dataset(kind: str, src: Path, out: Path, amass_root: Path | None) -> int:
    """Convert `src` into clips under `out`, then validate them and write the manifest
    (with the source's own train/val/test splits where it defines them)."""
    from engine.data import importers
    from engine.data.clip import write_clip

    if not src.exists():
        print(f"egoprimo data import: {src} does not exist")
        return 1
    splits: dict[str, str] = {}
    if kind == "amass" and src.is_file():
        written = [write_clip(importers.import_amass(src), out / src.name)]
    elif kind == "amass":
        written = importers.import_amass_tree(src, out)
    else:
        if kind == "humanml3d":
            if amass_root is None:
                print("egoprimo data import humanml3d: --amass AMASS_ROOT is required (HumanML3D indexes AMASS motions)")
                return 1
            report = importers.import_humanml3d(src, amass_root, out)
        else:
            report = importers.import_nymeria_tree(src, out) if not (src / "body").is_dir() else importers.import_nymeria(src, out)
        for line in report.problems:
            print(f"  skipped {line}")
        print(report.summary())
        written = report.written
        splits = {p.relative_to(out).as_posix(): report.splits[p.stem] for p in written if p.stem in report.splits}
    print(f"wrote {len(written)} clips to {out}")
    if not written:
        return 1
    return check(out, write=True, splits=splits)


def check(root: Path, write: bool, splits: dict[str, str] | None = None, quality: bool = True,
          thresholds: str = "auto") -> int:
    """Validate every clip of a dataset folder, print a summary and (with `quality`) the
    motion quality of the data; non-zero if any clip is refused or a quality threshold
    breaks. `splits` fixes the split of some clips (relative path -> split).

    thresholds: "auto" checks the synthetic world's thresholds on clips whose source is
    synth and reports other sources (mocap imports need not meet them); "synth" checks
    them on every clip; "none" reports only."""
    report, manifest = check_dataset(root, splits=splits)
    for line in report.lines():
        print(line)
    if write:
        print(f"manifest: {write_manifest(manifest)}")
    failed = bool(report.errors)
    if quality and manifest.entries:
        from dataclasses import replace

        from engine.data.quality import SYNTH_THRESHOLDS, dataset_quality

        chosen = {"auto": SYNTH_THRESHOLDS, "synth": replace(SYNTH_THRESHOLDS, sources=None), "none": None}
        if thresholds not in chosen:
            raise ValueError(f"thresholds must be one of {sorted(chosen)}, got {thresholds!r}")
        quality_report = dataset_quality(manifest, chosen[thresholds])
        for line in quality_report.lines():
            print(line)
        failed = failed or not quality_report.passed
    return 1 if failed else 0


def show(clip_path: Path, out: Path) -> int:
    from app.render import render_clip_video
    from engine.data.clip import read_clip

    clip = read_clip(clip_path)
    print(f"{clip_path}: {clip.n_frames} frames at {clip.fps:g} fps, streams {clip.streams()}")
    print(f"video: {render_clip_video(clip, out)}")
    return 0


def export(clip_path: Path, bvh: Path | None, amass: Path | None) -> int:
    from engine.data.clip import read_clip
    from engine.data.export import write_amass_npz, write_bvh

    if bvh is None and amass is None:
        print("egoprimo data export: give --bvh F.bvh and/or --amass F.npz")
        return 1
    clip = read_clip(clip_path, load_frames=False)
    if bvh is not None:
        print(f"bvh: {write_bvh(clip.pose_aa, clip.trans, clip.fps, bvh)}")
    if amass is not None:
        print(f"amass: {write_amass_npz(clip, amass)}")
    return 0


def subset(src: Path, text: str, out: Path) -> int:
    from engine.data.dataset import subset_dataset

    result = subset_dataset(src, out, text)
    print(f"kept {result.n_clips} of {result.n_scanned} clips (a narration matches {text!r})")
    print(f"manifest: {result.manifest_path}")
    return 0
