#!/usr/bin/env bash
# The acceptance runs of the recipe notebook: NominalScenes-sized and IntersectionScenes-sized sets generated from
# the embedded Helsinki map (a sample every 8 frames), TridentNetV2-STPF, seeds 0..2 with the default recipe and
# seed 0 with the reference recipe, each for its recipe's length (default: 4,900 steps in whole epochs; reference:
# 35 epochs) or for EPOCHS epochs where given; every run evaluated on its test split, then the seeds aggregated.
#   bash scripts/acceptance.sh [OUT] [EPOCHS]    (2-core CPU: ~1 min an epoch on the nominal set)
# STRETCHED=1: the same test splits, four times the training drives, spread over the map and three stretched
# copies of it (generate --warps 3 --train-samples; the recipe notebook, "Stretched maps"); ~4x the time an epoch
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/acceptance}
EPOCHS=${2:-}
LENGTH=(); [ -n "$EPOCHS" ] && LENGTH=(--epochs "$EPOCHS")
T=.venv/bin/tridentnet
SUFFIX=""; declare -A MORE=([nominal]="" [intersection]="")
if [ "${STRETCHED:-0}" = 1 ]; then
  SUFFIX="-w3x4"; MORE=([nominal]="--warps 3 --train-samples 24512" [intersection]="--warps 3 --train-samples 11696")
fi
for preset in nominal intersection; do
  # shellcheck disable=SC2086
  [ -f data/$preset-every8$SUFFIX/meta.json ] || $T generate --map helsinki --out data/$preset-every8$SUFFIX \
      --preset $preset --sample-every 8 --seed 0 ${MORE[$preset]}
done
run() {  # preset, recipe, seed
  local dir="$OUT/$1-$2-seed$3"
  [ -f "$dir/eval.json" ] && return 0
  if [ -f "$dir/checkpoints/last.ckpt" ]; then resume=(--resume "$dir/checkpoints/last.ckpt"); mv "$dir" "$dir.part"
    resume=(--resume "$dir.part/checkpoints/last.ckpt"); else resume=(); fi
  $T train --data data/$1-every8$SUFFIX --recipe "$2" --seed "$3" "${LENGTH[@]}" --out "$dir" --cache-dir data/cache \
      --accelerator cpu --devices 1 "${resume[@]}"
  $T evaluate --checkpoint "$dir/checkpoints/best.ckpt" --data data/$1-every8$SUFFIX --cache-dir data/cache \
      --json "$dir/eval.json"
}
for job in ${JOBS:-nominal:default:0 nominal:reference:0 intersection:default:0 nominal:default:1 \
    nominal:default:2 intersection:default:1 intersection:default:2 intersection:reference:0}; do
  IFS=: read -r preset recipe seed <<< "$job"
  run "$preset" "$recipe" "$seed"
done
for preset in nominal intersection; do
  ls "$OUT/$preset-default-seed"*/eval.json > /dev/null 2>&1 && \
    $T aggregate "$OUT/$preset-default-seed"*/eval.json --json "$OUT/$preset-default.json"
done
