"""The `egoprimo` command. Each subcommand parses its arguments and calls the library.

Subcommands that are not built yet still show their interface with --help, say
which issue brings them, and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXIT_NOT_BUILT = 2
EXIT_BAD_INPUT = 1

NOT_BUILT: dict[str, str] = {
}

DESCRIPTION = """\
EgoPriMo turns egocentric observations (a head-mounted camera and its pose) and a
text prompt into SMPL full-body motion, and drives a simulated Unitree G1 with it.

Run `egoprimo COMMAND --help` for each command's options."""


def _add(subparsers, name: str, help: str, **kwargs) -> argparse.ArgumentParser:
    """A subcommand whose --help starts with its one-line help (unless it has its own text)."""
    kwargs.setdefault("description", help[0].upper() + help[1:] + ".")
    return subparsers.add_parser(name, help=help, **kwargs)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="egoprimo", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = _add(sub, "run", help="the live app: REPL + simulated G1 + streaming engine + browser view + Zenoh "
                                "(the default command)")
    run.add_argument("--headless", action="store_true", help="no browser view (the REPL, the simulation and "
                                                             "Zenoh still run)")
    run.add_argument("--source", default="sim",
                     help="egocentric input: sim (the robot's head camera, default) | replay:F.npz (a clip) | "
                          "replay:F.mcap (a recorded session) | video:F | webcam[:N] | zenoh (JPEG frames and head "
                          "poses put on egoprimo/ROBOT/ego/frame and .../ego/pose); replays loop in real time")
    run.add_argument("--mode", choices=("generate", "mimic"), default="generate",
                     help="generate: motion from your prompts (default); mimic: reconstruct the wearer seen "
                          "through --source (not sim) and follow them")
    run.add_argument("--script", type=Path,
                     help="a file of lines 'T TEXT' (T: session seconds, optional; TEXT: a prompt or /command) "
                          "sent at T instead of typing")
    run.add_argument("--duration", type=float, help="stop after this many simulated seconds (run in real time)")
    run.add_argument("--record", type=Path, help="record the session to F.mcap")
    run.add_argument("--checkpoint", type=Path, help="model checkpoint (default: the shipped one)")
    run.add_argument("--zenoh-config", type=Path, help="Zenoh JSON5 config for real deployments (routers, TLS, "
                                                           "access control; example: docs/zenoh_deployment.json5); "
                                                           "default: peer on tcp/127.0.0.1:7447")
    run.add_argument("--port", type=int, default=8080, help="browser view port on 127.0.0.1 (default 8080; the "
                                                            "next free one if it is taken)")
    run.add_argument("--robot", default="g1", help="Zenoh key prefix: egoprimo/ROBOT/prompt, .../cmd, .../ego/frame, "
                                                   ".../ego/pose in; .../motion, .../robot/state, .../status, "
                                                   ".../error out; .../info to query (default g1)")
    run.add_argument("--steps", type=int, help="sampler steps per re-plan (default 5, the interactive sampler)")
    run.add_argument("--scene", default="default", metavar="SPEC",
                     help="the world the robot stands in: default (a furnished room: a table, a chair, a box and a "
                          "football 1.4 m ahead, in the head camera's view) | empty (a bare room) | seed:N (a random "
                          "room of the synthetic world, with a ball ahead) | F.json (a scene file; `egoprimo scene "
                          "dump default --out F.json` writes one to start from). Balls and boxes are simulated free "
                          "bodies; /reset puts them back")

    gen = _add(sub, "generate", help="generate, reconstruct or forecast one motion")
    gen.add_argument("--prompt", required=True, help="what the person does, e.g. 'wave with the right hand'")
    gen.add_argument("--clip", type=Path, help="clip whose egocentric frames / head poses condition the motion")
    gen.add_argument("--task", choices=("gen", "recon", "forecast"), default="gen", help="generation (default), reconstruction or forecasting")
    gen.add_argument("--checkpoint", type=Path,
                     help="model checkpoint folder written by `egoprimo train` (default: the shipped small model, "
                          "assets/checkpoints/small)")
    gen.add_argument("--steps", type=int, default=50,
                     help="sampler steps (default 50; for ddpm, respaced timesteps of 1000, 1000 = the full schedule)")
    gen.add_argument("--sampler", choices=("euler", "heun", "ddpm"),
                     help="flow models: euler (default, one model call a step) or heun (second order, two calls a "
                          "step); DDPM models (uniegomotion): ddpm (default)")
    gen.add_argument("--guidance", type=float,
                     help="classifier-free guidance scale on text and ego (default 2.5 for gen and forecast, "
                          "1 = none for recon and for DDPM models)")
    gen.add_argument("--fast", action="store_true",
                     help="the interactive sampler the app uses instead of --sampler/--steps/--guidance: "
                          "Euler 5 steps with guidance 2.5 (gen, forecast), Euler 8 (recon); under 300 ms for 8 s "
                          "on 2 cores")
    gen.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    gen.add_argument("--out", type=Path, required=True, help="motion clip to write (.npz)")
    gen.add_argument("--bvh", type=Path, help="also write a BVH")
    gen.add_argument("--video", type=Path, help="also render an mp4")
    gen.add_argument("--duration", type=float, default=8.0, help="seconds of motion (default 8)")
    gen.add_argument("--device", default="cpu", help="torch device (default cpu)")
    gen.add_argument("--threads", type=int, help="torch CPU threads")

    data = _add(sub, "data", help="make, import, check and look at datasets")
    data_sub = data.add_subparsers(dest="data_command", metavar="DATA_COMMAND", required=True)
    synth = _add(data_sub, "synth", help="generate clips of the synthetic egocentric world", description=(
        "Make the synthetic egocentric dataset: 8 s clips (30 fps SMPL motion of 1-3 skills, a head\n"
        "camera's 128x128 video at 10 fps and its pose, timed narrations, the scene) written as\n"
        "OUT/clip_NNNNNN.npz with OUT/manifest.json (train/val/test; test is held out). The same\n"
        "seed gives the same clips whatever --workers; an interrupted run resumes where it stopped."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    synth.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    synth.add_argument("--clips", type=int, required=True, help="number of 8 s clips")
    synth.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    synth.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    synth.add_argument("--skills", help="comma-separated skills the clips draw from (default: all); e.g. kick_ball "
                                        "for a dataset of kicks to mix into training at a small share")
    synth.add_argument("--stream-mix", metavar="FULL,TEXT,EGO", default="0.7,0.15,0.15",
                       help="shares of clips with every stream, text only (no ego frames or head pose) and ego "
                            "only (no narration); default 0.7,0.15,0.15")
    synth.add_argument("--overwrite", action="store_true", help="replace the clips already in --out")
    imp = _add(data_sub, 
        "import", help="convert AMASS, HumanML3D or Nymeria data into clips",
        description="Convert a dataset into canonical clips (30 fps, z-up) and write its manifest.\n"
        "  amass SRC        a folder of AMASS npz files (or one file)\n"
        "  humanml3d SRC    the HumanML3D folder (index.csv, texts/); needs --amass\n"
        "  nymeria SRC      one Nymeria sequence folder, or a folder of them",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    imp.add_argument("kind", choices=("amass", "humanml3d", "nymeria"), help="the source dataset's format")
    imp.add_argument("src", type=Path, help="the source folder (or, for amass, one file)")
    imp.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    imp.add_argument("--amass", type=Path, help="AMASS root folder (for humanml3d)")
    check = _add(data_sub, "check", help="validate every clip of a dataset, summarise it and measure its motion quality",
        description="Validate every clip of a dataset, summarise it, and measure the motion quality of the data\n"
        "(planted-foot displacement, EgoEgo foot sliding, ground penetration, air ratio, joint-limit\n"
        "violations, per source). Exits 1 when a clip is refused or a quality threshold breaks:\n"
        "planted feet < 2 mm/frame at 30 fps, no foot sole > 1 cm below the floor, air ratio < 0.02\n"
        "outside jumps (frames narrated as a jump, hop or leap).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    check.add_argument("dir", type=Path, help="dataset folder (clips .npz, manifest.json)")
    check.add_argument("--write-manifest", action="store_true", help="(re)write DIR/manifest.json")
    check.add_argument("--no-quality", action="store_true", help="skip the motion-quality report (validation only)")
    check.add_argument("--thresholds", choices=("auto", "synth", "none"), default="auto",
                       help="auto (default): the synthetic world's thresholds on clips of source synth, other sources "
                       "(AMASS, HumanML3D, Nymeria) reported only; synth: those thresholds on every clip; none: report only")
    show = _add(data_sub, "show", help="render a clip (skeleton, head camera, ego frames) to mp4")
    show.add_argument("clip", type=Path, help="clip to render (.npz)")
    show.add_argument("--out", type=Path, required=True, help="video to write (.mp4)")

    sub_ = _add(data_sub, "subset", help="copy the clips whose narration matches a pattern into a new dataset",
        description="Make a dataset of the clips of SRC with a narration matching --text (a case-insensitive\n"
        "regular expression), each in its own split, hard-linked (or copied) into OUT with a manifest.\n"
        "Mix it into training with a weight to oversample what it names, e.g.\n"
        "  egoprimo data subset data/synth --text '\\b(left|right)\\b' --out data/sides\n"
        "  egoprimo train --data data/synth:0.7 --data data/sides:0.3 ...",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub_.add_argument("src", type=Path, help="source dataset folder (manifest.json)")
    sub_.add_argument("--text", required=True, help="regular expression a narration must match (case-insensitive)")
    sub_.add_argument("--out", type=Path, required=True, help="dataset folder to write")

    dex = _add(data_sub, "export", help="export a clip's motion to BVH (Blender) and/or AMASS-style npz")
    dex.add_argument("clip", type=Path, help="clip to export (.npz)")
    dex.add_argument("--bvh", type=Path, help="BVH file to write (y up, meters: Blender's default import)")
    dex.add_argument("--amass", type=Path, help="AMASS-style npz to write (poses (T, 156), trans, mocap_framerate)")

    train = _add(sub, "train", help="train the Triple-stream DiT (or an ablation / baseline, --model)")
    train.add_argument("--data", action="append", required=True, metavar="DIR[:WEIGHT]", help="dataset folder and its sampling share (repeatable)")
    train.add_argument("--model", choices=("triple", "single_concat", "uniegomotion"), default="triple",
                       help="triple (default, the Triple-stream DiT), single_concat (the ablation) or uniegomotion "
                            "(the DDPM baseline, trained on the windows with ego frames only)")
    train.add_argument("--preset", choices=("tiny", "small", "paper"), default="small",
                       help="model size (default small, the CPU one, 10.2 M parameters; single_concat's small is 9 "
                            "single-stream blocks and uniegomotion's 12 decoder blocks, 10.0 and 10.1 M: the same "
                            "parameter budget)")
    train.add_argument("--out", type=Path, required=True, help="run folder (checkpoints, logs)")
    train.add_argument("--steps", type=int, help="optimizer steps")
    train.add_argument("--resume", action="store_true", help="continue from the run folder's last checkpoint")
    train.add_argument("--init", type=Path, help="start from this checkpoint's weights (fine-tuning)")
    train.add_argument("--device", default="cpu", help="torch device (default cpu; cuda uses bf16 autocast)")
    train.add_argument("--threads", type=int, help="torch CPU threads")
    train.add_argument("--batch-size", type=int, default=16, help="global batch size (default 16)")
    train.add_argument("--lr", type=float, default=5e-5, help="AdamW learning rate (default 5e-5)")
    train.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant",
                       help="constant (default) or cosine decay to 0 at --steps")
    train.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    train.add_argument("--no-mirror", action="store_true",
                       help="do not add left<->right mirrored copies of windows whose text says left or right")
    train.add_argument("--frame-difference-weight", type=float, default=0.0, metavar="W",
                       help="add W times a loss on the error's frame-to-frame change beside eq. 1 (engine/flow.py: "
                            "same optimum, less jittery motion); default 0, eq. 1 exactly")
    train.add_argument("--image-grid", type=int, default=None, metavar="G",
                       help="give each ego frame G x G spatial image tokens beside its pooled one (where the ball is "
                            "in the view); default: the preset's (0 for small). With --init from a model without "
                            "them, the new tokens start as copies of the frame token. Not for uniegomotion")
    train.add_argument("--ego-windows-only", action="store_true",
                       help="draw only the windows that have ego frames (the data-recipe ablation: ego-only data "
                            "instead of the whole mixture; uniegomotion always does)")
    train.add_argument("--ckpt-every", type=int, default=1000, help="checkpoint every N steps (default 1000)")
    train.add_argument("--log-every", type=int, default=10, help="log the loss every N steps (default 10)")

    tev = _add(sub, "train-evaluator", help="train the text-motion evaluator (TMR-style)", description=(
        "Train the TMR-style text-motion evaluator that M-FID, SemSim and R-precision use: a motion\n"
        "encoder (HumanML3D-style 263-d features of 8 s windows) and a text encoder (all-MiniLM-L6-v2\n"
        "tokens) aligned by a contrastive loss on the windows with narrations of the train split.\n"
        "Writes OUT/model.safetensors and OUT/config.json (the evaluator, with its feature statistics),\n"
        "OUT/loss.csv, and OUT/retrieval.json: text -> motion R@1/5/10, MedR and R-precision top-1/2/3\n"
        "on the held-out split (test, or val when test is empty), also printed."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    tev.add_argument("--data", type=Path, action="append", required=True, metavar="DIR",
                     help="dataset folder with narrations (manifest.json); repeatable")
    tev.add_argument("--out", type=Path, required=True, help="evaluator folder to write")
    tev.add_argument("--steps", type=int, default=3000, help="optimizer steps (default 3000)")
    tev.add_argument("--batch-size", type=int, default=64, help="windows per batch (default 64)")
    tev.add_argument("--lr", type=float, default=1e-4, help="AdamW learning rate (default 1e-4)")
    tev.add_argument("--preset", choices=("tiny", "small"), default="small",
                     help="evaluator size (default small: TMR's width 256, 4 heads, latent 256)")
    tev.add_argument("--threads", type=int, help="torch CPU threads")
    tev.add_argument("--seed", type=int, default=0, help="random seed (default 0)")

    ev = _add(sub, "eval", help="metrics and the paper's tables for a checkpoint", description=(
        "Run reconstruction, generation and forecasting with a checkpoint (and --compare ones) on a\n"
        "dataset split and measure them: MPJPE, PA-MPJPE, foot sliding, air ratio, penetration,\n"
        "M-FID / SemSim / R-precision / diversity (with an evaluator), object-directed accuracy and\n"
        "head consistency, with 95 % bootstrap intervals and per-skill breakdowns.\n"
        "Writes OUT/report.md (the paper's tables 1-3), OUT/results.json, OUT/plots/, OUT/filmstrips/."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ev.add_argument("--checkpoint", type=Path,
                    help="our checkpoint, named EgoPriMo in the tables (default: the shipped one)")
    ev.add_argument("--compare", action="append", default=[], metavar="NAME=CKPT[@STEPS]",
                    help="another checkpoint to evaluate under NAME (repeatable): baselines and ablations, e.g. "
                         "UniEgoMotion=runs/uem/checkpoint; a DDPM model samples with its DDPM sampler. @STEPS "
                         "samples this one with STEPS steps instead of --steps, e.g. "
                         "'UniEgoMotion 1000=runs/uem/checkpoint@1000' (its whole DDPM chain)")
    ev.add_argument("--data", type=Path, required=True, help="dataset folder with a manifest.json")
    ev.add_argument("--split", default="test", help="split to evaluate on (default test, the held-out family)")
    ev.add_argument("--tasks", default="recon,gen,forecast", help="comma-separated tasks (default all three)")
    ev.add_argument("--steps", type=int, default=50,
                    help="sampling steps (default 50: the paper's Euler steps; DDPM models: 50 respaced)")
    ev.add_argument("--samples", type=int, help="at most this many clips of the split (default all)")
    ev.add_argument("--seeds", type=int, default=1, help="samples per clip and task, seeds 0..K-1 (default 1)")
    ev.add_argument("--evaluator", type=Path,
                    help="text-motion evaluator folder (default: the shipped assets/evaluator; without one M-FID, "
                         "SemSim and R-precision are n/a)")
    ev.add_argument("--out", type=Path, required=True, help="report folder (report.md, results.json, plots)")
    ev.add_argument("--quick", action="store_true",
                    help="a CI-sized run: at most 4 clips and 10 sampling steps")
    ev.add_argument("--threads", type=int, help="torch CPU threads")

    robot = _add(sub, "robot", help="retarget to, play on and control the Unitree G1")
    robot_sub = robot.add_subparsers(dest="robot_command", metavar="ROBOT_COMMAND", required=True)
    rt = _add(robot_sub, "retarget", help="SMPL motion -> G1 joint trajectory (CSV)", description=(
        "Retarget an SMPL motion clip (egoprimo-clip-v1 .npz, e.g. from `egoprimo generate`) to the\n"
        "Unitree G1 with placo's kinematics QP: body-part scaling, stance feet pinned on the floor,\n"
        "the centre of mass over the support polygon, joint and velocity limits (robot/retarget.py).\n"
        "Writes OUT (per frame: root x y z, root quaternion x y z w, the 29 joint angles in the\n"
        "URDF's order; no header) and OUT with .npz (joint names, fps, foot contacts)."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    rt.add_argument("motion", type=Path, help="SMPL motion clip (.npz)")
    rt.add_argument("--out", type=Path, required=True, help="robot CSV to write (36 columns, no header)")
    pl = _add(robot_sub, "play", help="play a G1 CSV kinematically", description=(
        "Render a G1 motion CSV (from `egoprimo robot retarget`) kinematically: the robot's meshes posed\n"
        "frame by frame, no physics, beside the SMPL skeleton it came from (--source, orange), so a\n"
        "person can judge the retargeting: feet that slide or float, hands that miss."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    pl.add_argument("csv", type=Path, help="robot CSV (root xyz, quat xyzw, 29 joints; its .npz beside it)")
    pl.add_argument("--video", type=Path, help="mp4 to write (required until the browser view exists)")
    pl.add_argument("--source", type=Path, help="the SMPL motion clip (.npz) the CSV was retargeted from")
    tr = _add(robot_sub, "track", help="track a motion with the whole-body controller", description=(
        "Retarget an SMPL motion clip to the G1, then run it in MuJoCo under the placo whole-body\n"
        "dynamics QP (robot/control.py, 250 Hz, physics 500 Hz). Prints the tracking error (robot\n"
        "keypoints vs the retargeted reference, cm), foot slip, QP failures, `falls: N` and the\n"
        "real-time factor. A reference that walks, turns or side-steps is followed by stepping\n"
        "(robot/stepping.py: footsteps toward where its feet land, placo's walk pattern, 0.1 m steps\n"
        "at the robot's own pace; the arms hold the stand pose meanwhile), then the path error; other\n"
        "references keep the feet planted. A kick (a foot off the floor and 10 cm up while the other\n"
        "stands) is swung in single support: the balance shifted onto the standing foot, the swing\n"
        "fitted into what the G1 holds on one foot (25 cm ahead, 12 cm high, at least 1 s), then\n"
        "landed; --no-free-swings walks its approach and landing and leaves the swing out."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    tr.add_argument("motion", type=Path, help="SMPL motion clip (.npz)")
    tr.add_argument("--headless", action="store_true", help="no browser view")
    tr.add_argument("--video", type=Path, help="render an mp4 of the robot beside the reference")
    tr.add_argument("--push", type=float, metavar="N",
                    help="push the pelvis forward with N newtons for 0.2 s at t = 1 s")
    tr.add_argument("--no-free-swings", dest="free_swings", action="store_false",
                    help="walk a kick's approach and landing, leave its swing out (default: swing it on one foot)")

    scene = _add(sub, "scene", help="the worlds `egoprimo run --scene` takes: write one as a scene file, check one")
    scene_sub = scene.add_subparsers(dest="scene_command", metavar="SCENE_COMMAND", required=True)
    sd = _add(scene_sub, "dump", help="write a scene as a scene file (JSON) to edit and pass to run --scene",
              description=(
                  "Write the scene of a --scene SPEC (default | empty | seed:N | F.json) as a scene file\n"
                  "(egoprimo-scene-v1, engine/scene_file.py): the room's surfaces and light, and each object's\n"
                  "kind, pos, quat_wxyz, size, rgba and free. Edit it, then `egoprimo run --scene F.json`."),
              formatter_class=argparse.RawDescriptionHelpFormatter)
    sd.add_argument("spec", nargs="?", default="default", help="the scene to write (default: default)")
    sd.add_argument("--out", type=Path, required=True, help="scene file to write (.json)")
    sc = _add(scene_sub, "check", help="read a --scene SPEC as run would and list its objects (exit 1 if refused)")
    sc.add_argument("spec", help="default | empty | seed:N | F.json")

    rp = _add(sub, "replay", help="replay a recorded session: a timeline in the browser view, or re-simulated "
                                  "with --headless")
    rp.add_argument("mcap", type=Path, help="recorded session (.mcap)")
    rp.add_argument("--headless", action="store_true",
                    help="no browser view: re-simulate the recorded motion on a fresh G1 and print how it went")
    rp.add_argument("--fast", action="store_true", help="with --headless: simulate as fast as the CPU allows")
    rp.add_argument("--port", type=int, default=8080, help="browser view port on 127.0.0.1 (default 8080)")
    rp.add_argument("--duration", type=float, help="serve the view this many seconds, then exit (default: "
                                                   "until Ctrl-C)")
    ex = _add(sub, "export", help="export a recorded session")
    ex.add_argument("mcap", type=Path, help="recorded session (.mcap)")
    ex.add_argument("--bvh", type=Path, help="write the session's SMPL motion as BVH")
    ex.add_argument("--csv", type=Path, help="write the robot's trajectory as CSV")

    bench = _add(sub, "bench", help="benchmarks: kinematics, model, encoders, robot, the live app, Zenoh and the "
                                    "browser view")
    bench.add_argument("--quick", action="store_true", help="a smoke run: 3 repeats, one clip and only the "
                                                             "evaluation and interactive samplers for quality, 10 s "
                                                             "live and remote sessions")
    bench.add_argument("--out", type=Path, help="also write the results as JSON here")
    bench.add_argument("--only", default="", help="comma-separated sections: motion, model, synth, encoders, robot, "
                                                  "control, quality, live, remote (Zenoh prompt-to-motion and "
                                                  "the view's update rate with a headless Chromium; default: all)")
    bench.add_argument("--live-duration", type=float, help="simulated seconds of the live session (default 60; "
                                                           "10 with --quick; the 10-minute memory run is 600)")
    return parser


def _command_name(args: argparse.Namespace) -> str:
    for attr in ("data_command", "robot_command", "scene_command"):
        if getattr(args, attr, None):
            return f"{args.command} {getattr(args, attr)}"
    return args.command or "run"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    name = _command_name(args)
    if name in NOT_BUILT:
        print(f"egoprimo {name}: not built yet; it comes with {NOT_BUILT[name]}.", file=sys.stderr)
        if args.command is None:
            print("Run `egoprimo --help` to see what is built.", file=sys.stderr)
        return EXIT_NOT_BUILT
    from engine.errors import EgoPriMoError

    try:
        if name == "run":
            from app.run_command import run_command

            return run_command(getattr(args, "headless", False), getattr(args, "source", "sim"),
                               getattr(args, "mode", "generate"), getattr(args, "script", None),
                               getattr(args, "duration", None), getattr(args, "record", None),
                               getattr(args, "checkpoint", None), getattr(args, "steps", None),
                               getattr(args, "robot", "g1"), getattr(args, "zenoh_config", None),
                               getattr(args, "port", 8080), getattr(args, "scene", "default"))
        if name in ("scene dump", "scene check"):
            from app.scene_commands import scene_check_command, scene_dump_command

            if name == "scene dump":
                return scene_dump_command(args.spec, args.out)
            return scene_check_command(args.spec)
        if name == "replay":
            from app.session_commands import replay_command

            return replay_command(args.mcap, args.headless, realtime=not args.fast, port=args.port,
                                  duration_s=args.duration)
        if name == "export":
            from app.session_commands import export_command

            return export_command(args.mcap, args.bvh, args.csv)
        if name == "data synth":
            from app.data_commands import synth

            return synth(args.out, args.clips, args.seed, args.workers, args.overwrite, args.skills, args.stream_mix)
        if name == "data import":
            from app.data_commands import import_dataset

            return import_dataset(args.kind, args.src, args.out, args.amass)
        if name == "data check":
            from app.data_commands import check

            return check(args.dir, args.write_manifest, quality=not args.no_quality, thresholds=args.thresholds)
        if name == "data show":
            from app.data_commands import show

            return show(args.clip, args.out)
        if name == "data subset":
            from app.data_commands import subset

            return subset(args.src, args.text, args.out)
        if name == "data export":
            from app.data_commands import export

            return export(args.clip, args.bvh, args.amass)
        if name == "robot retarget":
            from app.robot_commands import retarget_command

            return retarget_command(args.motion, args.out)
        if name == "robot track":
            from app.robot_commands import track_command

            return track_command(args.motion, args.headless, args.video, args.push, args.free_swings)
        if name == "robot play":
            from app.robot_commands import play_command

            return play_command(args.csv, args.video, args.source)
        if name == "generate":
            from app.generate_command import generate_command

            return generate_command(args.prompt, args.checkpoint, args.out, args.clip, args.task, args.steps,
                                    args.sampler, args.seed, args.duration, args.guidance, args.bvh, args.video,
                                    args.device, args.threads, fast=args.fast)
        if name == "train":
            from app.train_command import train_command

            return train_command(args.data, args.preset, args.out, args.steps, args.resume, args.init, args.device,
                                 args.threads, args.batch_size, args.lr, args.seed, args.ckpt_every, args.log_every,
                                 args.lr_schedule, args.model, mirror=not args.no_mirror,
                                 frame_difference_weight=args.frame_difference_weight, image_grid=args.image_grid,
                                 ego_windows_only=args.ego_windows_only)
        if name == "train-evaluator":
            from app.train_evaluator_command import train_evaluator_command

            return train_evaluator_command(args.data, args.out, args.steps, args.batch_size, args.lr, args.preset,
                                           args.threads, args.seed)
        if name == "eval":
            from app.eval_command import eval_command

            return eval_command(args.checkpoint, args.data, args.tasks, args.out, args.quick, args.compare,
                                args.split, args.steps, args.samples, args.seeds, args.evaluator, args.threads,
                                argv=list(sys.argv[1:] if argv is None else argv))
        if name == "bench":
            from app.bench import run_benchmarks

            only = tuple(name.strip() for name in args.only.split(",") if name.strip())
            return run_benchmarks(quick=args.quick, out=args.out, only=only, live_duration_s=args.live_duration)
    except EgoPriMoError as exc:
        print(f"egoprimo {name}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    parser.error(f"unknown command {name!r}")
    return EXIT_NOT_BUILT


if __name__ == "__main__":
    sys.exit(main())
