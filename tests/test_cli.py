import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from app.cli import NOT_BUILT, main
from conftest import make_clip
from test_importers import humanml_tree  # noqa: F401  (a fixture)
from engine.data.clip import write_clip


def test_console_script_help():
    exe = shutil.which("egoprimo")
    assert exe, "the egoprimo console script is not installed (pip install -e .)"
    out = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for command in ("run", "generate", "data", "train", "eval", "robot", "replay", "export", "bench"):
        assert command in out.stdout


def test_python_dash_m_works():
    out = subprocess.run([sys.executable, "-m", "app", "data", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "import" in out.stdout and "check" in out.stdout


def test_replay_and_export_of_a_missing_file_say_so(capsys, tmp_path):
    assert main(["replay", str(tmp_path / "s.mcap"), "--headless"]) == 1
    assert "no recording at" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "s.mcap")]) == 1
    assert "say what to write: --bvh F.bvh and/or --csv F.csv" in capsys.readouterr().err


def test_every_not_built_entry_names_an_issue():
    assert all("issue" in text for text in NOT_BUILT.values())


def test_data_check_and_show(tmp_path, capsys):
    data = tmp_path / "data"
    write_clip(make_clip(n_frames=45), data / "a.npz")
    assert main(["data", "check", str(data), "--write-manifest"]) == 0
    out = capsys.readouterr().out
    assert "1 clips" in out and str(data / "manifest.json") in out
    video = tmp_path / "a.mp4"
    assert main(["data", "show", str(data / "a.npz"), "--out", str(video)]) == 0
    assert f"video: {video}" in capsys.readouterr().out
    cap = cv2.VideoCapture(str(video))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 45
    ok, frame = cap.read()
    assert ok and frame.shape == (400, 800, 3) and frame.std() > 5


def test_data_check_fails_on_a_refused_clip(tmp_path, capsys):
    (tmp_path / "bad.npz").write_bytes(b"junk")
    assert main(["data", "check", str(tmp_path)]) == 1
    assert "refused: 1" in capsys.readouterr().out


def test_bad_input_is_a_one_line_error_not_a_traceback(tmp_path, capsys):
    assert main(["data", "show", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "x.mp4")]) == 1
    err = capsys.readouterr().err
    assert "missing.npz: field '<file>': no such file" in err and "Traceback" not in err


def test_data_import_amass_writes_clips_and_manifest(tmp_path, capsys):
    from engine.data.dataset import read_manifest
    from test_importers import write_amass

    write_amass(tmp_path / "src/CMU/01/01_01_poses.npz", seed=1)
    write_amass(tmp_path / "src/CMU/01/01_02_poses.npz", seed=2)
    assert main(["data", "import", "amass", str(tmp_path / "src"), "--out", str(tmp_path / "out")]) == 0
    manifest = read_manifest(tmp_path / "out")
    assert sorted(e.path for e in manifest.entries) == ["CMU/01/01_01_poses.npz", "CMU/01/01_02_poses.npz"]
    assert all(e.fps == 30.0 and e.source == "amass" for e in manifest.entries)
    single = tmp_path / "src/CMU/01/01_01_poses.npz"
    assert main(["data", "import", "amass", str(single), "--out", str(tmp_path / "one")]) == 0
    assert len(read_manifest(tmp_path / "one").entries) == 1


def test_data_import_humanml3d_keeps_its_splits(humanml_tree, tmp_path, capsys):
    from engine.data.dataset import read_manifest

    hml, amass, _ = humanml_tree
    out = tmp_path / "hml_out"
    assert main(["data", "import", "humanml3d", str(hml), "--out", str(out)]) == 1  # --amass is required
    assert "--amass AMASS_ROOT is required" in capsys.readouterr().out
    assert main(["data", "import", "humanml3d", str(hml), "--amass", str(amass), "--out", str(out)]) == 0
    splits = {e.path: e.split for e in read_manifest(out).entries}
    assert splits["000002.npz"] == "test" and splits["000000.npz"] == "train"
    assert all(read_manifest(out).entries[i].streams["text"] for i in range(len(splits)))


def test_data_import_nymeria(tmp_path, capsys):
    from engine.data.dataset import read_manifest
    from test_importers import write_nymeria

    write_nymeria(tmp_path / "nymeria/seq_a", duration_s=20.0)
    assert main(["data", "import", "nymeria", str(tmp_path / "nymeria"), "--out", str(tmp_path / "out")]) == 0
    entries = read_manifest(tmp_path / "out").entries
    assert entries and all(e.streams["head"] and e.source == "nymeria" for e in entries)


def test_data_import_of_a_missing_folder(tmp_path, capsys):
    assert main(["data", "import", "amass", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 1
    assert "does not exist" in capsys.readouterr().out


def test_data_export_writes_bvh_and_amass(tmp_path, capsys):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import bvhio

    write_clip(make_clip(n_frames=20), tmp_path / "a.npz")
    assert main(["data", "export", str(tmp_path / "a.npz")]) == 1
    assert "give --bvh" in capsys.readouterr().out
    bvh, npz = tmp_path / "a.bvh", tmp_path / "a_amass.npz"
    assert main(["data", "export", str(tmp_path / "a.npz"), "--bvh", str(bvh), "--amass", str(npz)]) == 0
    out = capsys.readouterr().out
    assert f"bvh: {bvh}" in out and f"amass: {npz}" in out
    assert len(bvhio.readAsHierarchy(str(bvh)).layout()) == 24  # the SMPL joints
    assert np.load(npz)["poses"].shape == (20, 156)


@pytest.mark.slow
def test_bench_quick_runs_and_writes_json(tmp_path, capsys):
    import json

    from app.bench_remote import browser_skip_reason

    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--out", str(out)]) == 0
    results = json.loads(out.read_text())["results"]
    for key in ("fk_numpy_240_frames_per_s", "motion_to_features_frames_per_s", "image_ms_per_frame_batch8", "text_ms_single",
                "small_forward_ms", "small_euler4_8s_ms", "params_paper", "euler50_recon_mpjpe_mm",
                "interactive_gen_euler5_cfg2.5_sampling_ms", "interactive_recon_euler8_recon_mpjpe_mm",
                "retarget_offline_frames_per_s", "retarget_online_step_median_ms", "control_solve_median_ms",
                "control_closed_loop_real_time_factor_with_head_camera_10fps", "live_prompt_to_motion_median_ms",
                "live_replan_median_ms_last_50", "live_real_time_factor_median", "zenoh_prompt_to_motion_ms_median"):
        assert results[key] > 0
    assert results["live_prompts"] >= 2 and results["live_engine_errors"] == 0
    printed = capsys.readouterr().out
    assert f"results: {out}" in printed
    if browser_skip_reason():  # no Chromium here (CI requires one: there the reason raises)
        assert "skipped the browser half: no Chromium on this machine" in printed
        assert "view_updates_per_s_median_browser_connected" not in results
    else:
        assert results["view_updates_per_s_median_browser_connected"] > 0


def test_bench_only_names_its_sections(capsys):
    assert main(["bench", "--only", "motion,nonsense"]) == 1
    assert "--only nonsense: the sections are motion, model" in capsys.readouterr().err


def test_data_synth_names_the_skills_it_knows(tmp_path, capsys):
    assert main(["data", "synth", "--out", str(tmp_path / "k"), "--clips", "1", "--skills", "kick_ball,fly"]) == 1
    assert "unknown skills ['fly']; the skills are bend_down" in capsys.readouterr().out
    assert not (tmp_path / "k").exists()
    assert main(["data", "synth", "--out", str(tmp_path / "k"), "--clips", "1", "--stream-mix", "0.5,0.5"]) == 1
    assert "--stream-mix '0.5,0.5': give three shares >= 0 (full, text only, ego only)" in capsys.readouterr().out
    assert main(["data", "synth", "--out", str(tmp_path / "k"), "--clips", "1", "--stream-mix", "0.5,0.6,0"]) == 1
    assert "stream_mix and split_fractions must each sum to 1" in capsys.readouterr().out
    assert not (tmp_path / "k").exists()


@pytest.mark.slow
def test_data_synth_then_check_and_show(tmp_path, capsys):
    out = tmp_path / "synth"
    assert main(["data", "synth", "--out", str(out), "--clips", "3", "--seed", "1"]) == 0
    text = capsys.readouterr().out
    assert "made 3 clips" in text and f"manifest: {out / 'manifest.json'}" in text
    assert main(["data", "check", str(out)]) == 0
    assert "3 clips" in capsys.readouterr().out
    assert main(["data", "synth", "--out", str(out), "--clips", "3", "--seed", "2"]) == 1
    assert "made with seed 1" in capsys.readouterr().out
    video = tmp_path / "clip.mp4"
    assert main(["data", "show", str(out / "clip_000000.npz"), "--out", str(video)]) == 0
    assert cv2.VideoCapture(str(video)).get(cv2.CAP_PROP_FRAME_COUNT) == 240


def test_scene_dump_writes_a_file_run_takes_and_check_lists_it(tmp_path, capsys):
    out = tmp_path / "room.json"
    assert main(["scene", "dump", "--out", str(out)]) == 0
    assert f"wrote {out}: --scene default, a room of 8.0 x 8.0 m: table at" in capsys.readouterr().out
    assert main(["scene", "check", str(out)]) == 0
    listed = capsys.readouterr().out
    assert "4 objects, none on the robot's start footprint" in listed and "obj3_ball    free" in listed
    assert main(["scene", "dump", "seed:2", "--out", str(tmp_path / "x.txt")]) == 1
    assert "a scene file ends in .json" in capsys.readouterr().err


def test_run_refuses_a_bad_scene_before_loading_the_model(tmp_path, capsys):
    import json

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "egoprimo-scene-v1", "objects": [
        {"kind": "table", "pos": [2, 0, 0.375], "size": [0.8, 1.2, 0.75]},
        {"kind": "box", "pos": [0.1, 0, 0.2], "size": [0.4, 0.4, 0.4]},
        {"kind": "ball", "pos": [1.4, 0, 0.11], "size": [1, -2]}]}))
    assert main(["run", "--headless", "--scene", str(bad), "--duration", "1"]) == 1
    captured = capsys.readouterr()
    assert f"egoprimo run: {bad}: field 'objects[2].size': expected 3 positive numbers, got [1, -2]" in captured.err
    assert "loading" not in captured.out  # refused before the model's process starts
    data = json.loads(bad.read_text())
    data["objects"][2]["size"] = [0.22, 0.22, 0.22]
    bad.write_text(json.dumps(data))
    assert main(["run", "--headless", "--scene", str(bad), "--duration", "1"]) == 1
    assert "field 'objects[1]': the box obj1_box at (0.1, 0) overlaps the robot's start footprint" in \
        capsys.readouterr().err
    assert main(["run", "--headless", "--scene", "seed:-1", "--duration", "1"]) == 1
    assert "seed:N takes N >= 0" in capsys.readouterr().err
