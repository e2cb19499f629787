#!/usr/bin/env bash
# The shipped checkpoints (or CKPT=dir holding detector/ and the methods) on scenes outside
# the test split, each against the frozen detector on the same tasks (paired bootstrap):
#     benchmarks/unseen_scenes.sh [val|holdout] [OUT]
# Collects data/cpu_{val,holdout} first if missing (about 5 min); writes OUT/*.json, *.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
scenes=${1:-val}
out=${2:-runs/$scenes}
C=${CKPT:-checkpoints/cpu}
S=data/cpu_$scenes
case $scenes in val|holdout) ;; *) echo "scenes: val or holdout, not '$scenes'" >&2; exit 2;; esac
[ -f $S/manifest.json ] || interactron collect -c configs/cpu_$scenes.yaml
mkdir -p "$out"
row() {
  name=$1; shift
  [ -f "$out/$name.json" ] || interactron evaluate --store $S --other-scenes \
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
python benchmarks/policy_reach.py --store $S --policy $C/interactron $C/interactron-rand \
  --out "$out/reach.json" | tee "$out/reach.txt"
