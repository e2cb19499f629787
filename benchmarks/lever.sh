#!/usr/bin/env bash
# Train one method of the CPU preset from the shipped detector with some --set options, then
# score it against the frozen detector on the validation, held-out and test scenes:
#     benchmarks/lever.sh OUT METHOD [KEY=VALUE ...]
# e.g. benchmarks/lever.sh runs/curve/mf-s25 multi-frame train.scenes=25 train.epochs=24
# Writes OUT/ (the run; a finished one is kept) and OUT.{val,holdout,test}.{json,txt}; the
# validation and held-out stores are collected first if missing (about 5 min each).
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
[ $# -ge 2 ] || { echo "usage: benchmarks/lever.sh OUT METHOD [KEY=VALUE ...]" >&2; exit 2; }
out=$1; method=$2; shift 2
sets=(--set train.detector=checkpoints/cpu/detector)
for kv in "$@"; do sets+=(--set "$kv"); done
mkdir -p "$(dirname "$out")"
[ -f "$out/test_metrics.json" ] || interactron train -c configs/cpu.yaml --method "$method" \
  --out "$out" "${sets[@]}" > "$out.log" 2>&1
. benchmarks/scenes.sh
for s in val holdout test; do
  scene_store $s
  interactron evaluate --checkpoint "$out" --store $S "${other[@]}" \
    --against checkpoints/cpu/detector --out "$out.$s.json" > "$out.$s.txt" 2>&1
  echo "$s: $(grep 'gain over' "$out.$s.txt" | sed 's/.*tasks: //')"
done
