#!/usr/bin/env bash
# The equal-budget comparison behind docs/report_baselines (the paper's tables 1-3 on the
# synthetic world): four `small` models trained from scratch with the same budget on the same
# clips, then `egoprimo eval` of all of them beside the shipped checkpoint (two reports).
#
#   EgoPriMo                 Triple-stream DiT, the whole mixture (text-only windows too)
#   Single-stream concat     the fusion ablation, the whole mixture
#   EgoPriMo, ego-only data  the data-recipe ablation: only windows with ego frames
#   UniEgoMotion             the DDPM baseline (engine/baselines/uniegomotion.py), ego windows
#                            only as its paper retrains it; sampled with 50 respaced steps (the
#                            tables) and with its whole 1000-step chain (6 clips, REPORT/uniegomotion_1000_steps)
#
# Budget: 1000 optimizer steps of batch 16, AdamW lr 2e-4 cosine, 10.0-10.2 M parameters each.
# Usage:  bench/baselines.sh [DATA_DIR] [RUNS_DIR] [REPORT_DIR]
#         (defaults data, runs and docs/report_baselines in the repository). Missing datasets are
#         synthesized first. Resumable: rerun it after an interruption; a run continues from
#         its last checkpoint (every 100 steps) and finished runs are skipped. Two runs train
#         side by side with one thread each (on 2 cores: ~2.3 h for UniEgoMotion and for the
#         single-stream model at 7-8 s a step, ~1.3 h for each DiT at 3-4 s; logs in RUNS_DIR/budget_*.log).
set -euo pipefail
if [ "${1:-}" = "-h" ] || [ "${1:-}" = "--help" ]; then
  sed -n '2,/^set -euo/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'
  exit 0
fi
ROOT=$(cd "$(dirname "$0")/.." && pwd)
DATA=$(realpath -m "${1:-$ROOT/data}")
RUNS=$(realpath -m "${2:-$ROOT/runs}")
REPORT=$(realpath -m "${3:-$ROOT/docs/report_baselines}")
cd "$ROOT"
export OMP_NUM_THREADS=1
mkdir -p "$DATA" "$RUNS"

synth() {  # name, options
  if [ ! -f "$DATA/$1/manifest.json" ]; then
    echo "synthesizing $DATA/$1"
    egoprimo data synth --out "$DATA/$1" $2
  fi
}
synth synth500 "--clips 500 --seed 0 --workers 2"
synth synth_kickwide300 "--clips 300 --seed 4 --skills kick_ball --stream-mix 0.5,0,0.5 --workers 2"
synth synth_kick5 "--clips 400 --seed 5 --skills kick_ball --stream-mix 0.5,0,0.5 --workers 2"

MIX="--data $DATA/synth500:0.8 --data $DATA/synth_kickwide300:0.1 --data $DATA/synth_kick5:0.1"
BUDGET="--preset small --steps 1000 --batch-size 16 --lr 2e-4 --lr-schedule cosine --ckpt-every 100 --threads 1"

run() {  # name, model, extra options
  local out="$RUNS/budget_$1" resume=""
  if [ -f "$out/done" ]; then echo "$out: trained"; return; fi
  if [ -f "$out/checkpoint/training_state.pt" ]; then resume=--resume; fi
  echo "training $out (log: $out.log)"
  echo "start $(date -u)" >> "$out.time"
  egoprimo train --model "$2" $MIX $BUDGET $3 --out "$out" $resume >> "$out.log" 2>&1
  echo "end $(date -u)" >> "$out.time"
  touch "$out/done"
}
(run uem uniegomotion "" && run egoonly triple "--frame-difference-weight 1.0 --ego-windows-only") &
lane_a=$!
(run single single_concat "--frame-difference-weight 1.0" && run triple triple "--frame-difference-weight 1.0") &
lane_b=$!
wait $lane_a
wait $lane_b

# the tables: every model on the 17 held-out clips, 50 sampling steps (UniEgoMotion: 50 respaced DDPM steps)
egoprimo eval --checkpoint "$RUNS/budget_triple/checkpoint" \
  --compare "UniEgoMotion=$RUNS/budget_uem/checkpoint" \
  --compare "Single-stream concat=$RUNS/budget_single/checkpoint" \
  --compare "EgoPriMo, ego-only data=$RUNS/budget_egoonly/checkpoint" \
  --compare "EgoPriMo shipped (13400 steps)=assets/checkpoints/small" \
  --data "$DATA/synth500" --out "$REPORT" --threads 2
# UniEgoMotion's whole 1000-step chain beside its 50 respaced steps, on the first 6 of those clips
egoprimo eval --checkpoint "$RUNS/budget_triple/checkpoint" \
  --compare "UniEgoMotion=$RUNS/budget_uem/checkpoint" \
  --compare "UniEgoMotion, 1000 steps=$RUNS/budget_uem/checkpoint@1000" \
  --data "$DATA/synth500" --samples 6 --out "$REPORT/uniegomotion_1000_steps" --threads 2
