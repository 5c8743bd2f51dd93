#!/usr/bin/env bash
# The recipe comparison and ablation of the recipe notebook: the README main job's data (4,000 Helsinki samples,
# a sample every 8 frames), TridentNetV2-STPF, 10 epochs, seed 0, each run evaluated on the test split.
#   bash scripts/recipes.sh [OUT]        (about 6 minutes a run on 2 CPU cores, 11 runs)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/recipes}
T=.venv/bin/tridentnet
DATA=data/helsinki-4000-every8
[ -f $DATA/meta.json ] || $T generate --map helsinki --out $DATA --preset nominal --samples 4000 --sample-every 8 --seed 0
run() {  # name, then train arguments
  local name=$1; shift
  $T train --data $DATA --epochs 10 --seed 0 --out "$OUT/$name" --cache-dir data/cache --accelerator cpu --devices 1 "$@"
  $T evaluate --checkpoint "$OUT/$name/checkpoints/best.ckpt" --data $DATA --cache-dir data/cache --json "$OUT/$name/eval.json"
}
run default --recipe default
run reference --recipe reference
run default-hard --recipe default --cvae.bounds hard
run default-scale1 --recipe default --graph.position_scale 1
run default-constant --recipe default --optim.schedule constant
run default-closest --recipe default --loss.mse_mode closest
run default-closest-ce1 --recipe default --loss.mse_mode closest --loss.posterior_ce_weight 1
run default-ce1 --recipe default --loss.posterior_ce_weight 1
run default-rot10 --recipe default --augment.rotation_deg 10
run default-offroad1 --recipe default --loss.offroad_weight 1
run default-offroad10 --recipe default --loss.offroad_weight 10
