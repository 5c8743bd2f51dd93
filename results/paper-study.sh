#!/usr/bin/env bash
# The paper study's training runs (the runs `tridentnet experiment paper` is to reuse), until that command exists:
# the NominalScenes- and IntersectionScenes-sized sets with four times the training drives on the map and three
# stretched copies (generate --warps 3 --train-samples), test drives on the map as it is; each job a plain
# `tridentnet train --recipe default` into OUT/runs/<set>/<model>-seed<k> (its run.json records what it is),
# resumed from its last.ckpt when it was stopped, then scored on the test split under the drivable selection
# (the report carries the prior's arg-max row beside it).
#   bash results/paper-study.sh [OUT]          (2 AVX2 cores: the raster TridentNet trains at ~0.8 steps/s,
#                                               ~1 h 45 min a run of 4,995 steps; TridentNetV2 about twice as fast)
# JOBS="set:model:variant:seed ..." picks the jobs (default: the raster baseline first, it has never run here).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/paper-study}
T=.venv/bin/tridentnet
mkdir -p "$OUT"
declare -A MORE=([nominal]="--warps 3 --train-samples 24512" [intersection]="--warps 3 --train-samples 11696")
for preset in intersection nominal; do
  # shellcheck disable=SC2086
  [ -f "$OUT/data/$preset/meta.json" ] || $T generate --map helsinki --out "$OUT/data/$preset" --preset $preset \
      --sample-every 8 --seed 0 ${MORE[$preset]} || exit 1
done
run() {  # set, model, variant, seed
  local name="$2"; [ "$2" = tridentnet_v2 ] && name="$3"
  local dir="$OUT/runs/$1/$name-seed$4"
  [ -f "$dir/eval.json" ] && return 0
  local resume=()
  [ -f "$dir/checkpoints/last.ckpt" ] && resume=(--resume "$dir/checkpoints/last.ckpt")
  $T train --data "$OUT/data/$1" --model "$2" --variant "$3" --recipe default --seed "$4" --out "$dir" \
      --cache-dir "$OUT/data/cache" --accelerator cpu --devices 1 "${resume[@]}" || return 1
  $T evaluate --checkpoint "$dir/checkpoints/best.ckpt" --data "$OUT/data/$1" --cache-dir "$OUT/data/cache" \
      --selection drivable --json "$dir/eval.json"
}
for job in ${JOBS:-intersection:tridentnet:stpf:0 nominal:tridentnet:stpf:0 intersection:tridentnet_v2:stpf:0 \
    nominal:tridentnet_v2:pf:0 nominal:tridentnet_v2:stcpf:0 intersection:tridentnet:stpf:1 nominal:tridentnet:stpf:1 \
    intersection:tridentnet:stpf:2 nominal:tridentnet:stpf:2 nominal:tridentnet_v2:stpf:0}; do
  IFS=: read -r set model variant seed <<< "$job"
  echo "=== $(date -u +%FT%TZ) $job"
  run "$set" "$model" "$variant" "$seed"
  echo "=== $(date -u +%FT%TZ) done $job (exit $?)"
done
