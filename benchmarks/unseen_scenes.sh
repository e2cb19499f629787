#!/usr/bin/env bash
# The shipped checkpoints (or CKPT=dir holding detector/ and the methods) on scenes nobody
# trained on, each against the frozen detector on the same tasks (paired bootstrap):
#     benchmarks/unseen_scenes.sh [val|holdout|test] [OUT]
# val, holdout: data/cpu_val, data/cpu_holdout (collected first if missing, about 5 min);
# test: the test split of data/cpu. Writes OUT/*.json, *.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
scenes=${1:-val}
out=${2:-runs/$scenes}
C=${CKPT:-checkpoints/cpu}
. benchmarks/scenes.sh
scene_store "$scenes"
mkdir -p "$out"
row() {
  name=$1; shift
  [ -f "$out/$name.json" ] || interactron evaluate --store $S "${other[@]}" \
    --against $C/detector --out "$out/$name.json" "$@" > "$out/$name.txt" 2>&1
  echo "$name: $(grep 'gain over' "$out/$name.txt" | sed 's/.*tasks: //')"
}
row multi-frame --checkpoint $C/multi-frame
row interactron-rand --checkpoint $C/interactron-rand
row interactron --checkpoint $C/interactron
row interactron-no-adapt --checkpoint $C/interactron --no-adapt
row multi-frame-pseudo-label --checkpoint $C/multi-frame --method multi-frame-pseudo-label
row tent --checkpoint $C/detector --method tent
row view-teacher --checkpoint $C/detector --method view-teacher
[ $scenes = test ] || python benchmarks/policy_reach.py --store $S --policy $C/interactron $C/interactron-rand \
  --out "$out/reach.json" | tee "$out/reach.txt"
