#!/usr/bin/env bash
# The "more than 100 scenes" rows of docs/headroom.md (b'), from nothing to their scores, in one
# command that resumes: rerun it after a kill (or in a later session, with data/ and the user
# cache kept) and it goes on where it stopped. Collection, feature caches and training resume
# from their own checkpoints; a finished step is skipped.
#     benchmarks/more_scenes.sh [ROW ...]   default: mf-200 ir-200 mf-300 ir-300
# A row M-K trains method M (mf multi-frame, ir interactron-rand, i interactron) on K scenes
# (100 of the preset's world, 100 more of each extra world) for the preset's 6 epochs, from the
# shipped detector, and writes runs/scenes/ROW{,.val,.holdout,.test}.{json,txt} (against the
# frozen detector) and runs/scenes/ROW.vs100.{val,holdout,test}.txt (against the shipped
# 100-scene run of the same method, on the same tasks).
# Suffixes: -prior adds the view teacher's loss to the learned loss (adapt.view_prior=0.1),
# -reach has the learned policy imitate reach instead of IFGA (train.trajectory_cost=reach; i
# only), -sN trains with seed N; e.g. ir-300-prior-s1, i-300-reach-prior.
# THREADS=2 trains on two torch threads (train.threads; the 200- and 300-scene Interactron-Rand
# rows of docs/headroom.md did), the default one.
# Costs on a 2-core machine (one thread a process): a 1000-task store ~15-30 min to collect,
# its cache 17-90 min, the runs of docs/headroom.md (b'); a -reach row's first run adds ~27 min
# to score every trajectory (kept beside the caches: later seeds read it); everything is
# logged to runs/scenes/.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
rows=("$@"); [ ${#rows[@]} -gt 0 ] || rows=(mf-200 ir-200 mf-300 ir-300)
mkdir -p runs/scenes
. benchmarks/scenes.sh
det=checkpoints/cpu/detector
bad() { echo "more_scenes: rows are M-K[-reach][-prior][-sN] with M mf, ir or i and K 200 or 300 (e.g. ir-300-prior-s1), not '$row'" >&2; exit 2; }
parse() {  # sets method, extras and options from $row, or exits naming the form
  local m k rest opt
  IFS=- read -r m k rest <<< "$row"
  case $m in
    mf) method=multi-frame ;;
    ir) method=interactron-rand ;;
    i) method=interactron ;;
    *) bad ;;
  esac
  case $k in
    200) extras=(data/cpu_more) ;;
    300) extras=(data/cpu_more data/cpu_more2) ;;
    *) bad ;;
  esac
  options=()
  for opt in ${rest//-/ }; do
    case $opt in
      prior) [ "$method" != multi-frame ] || bad; options+=(adapt.view_prior=0.1) ;;
      reach) [ "$method" = interactron ] || bad; options+=(train.trajectory_cost=reach) ;;
      s[0-9]*) [[ ${opt#s} =~ ^[0-9]+$ ]] || bad; options+=("seed=${opt#s}") ;;
      *) bad ;;
    esac
  done
}
for row in "${rows[@]}"; do parse; done  # every row checked before any work starts
for row in "${rows[@]}"; do
  parse
  for e in "${extras[@]}"; do  # collect resumes; a complete store is checked and kept
    interactron collect -c "configs/${e#data/}.yaml" --workers 1 >> "runs/scenes/collect.log" 2>&1
  done
  list=$(IFS=,; echo "[${extras[*]}]")
  echo "$row: caches"
  interactron cache -c configs/cpu.yaml --detector $det --set "train.extra_stores=$list" \
    >> runs/scenes/cache.log 2>&1
  for s in val holdout; do
    scene_store $s
    interactron cache -c "configs/cpu_$s.yaml" --detector $det --split test \
      >> runs/scenes/cache.log 2>&1
  done
  echo "$row: train and score against the frozen detector"
  benchmarks/lever.sh "runs/scenes/$row" "$method" "train.extra_stores=$list" \
    "train.threads=${THREADS:-1}" "${options[@]}"
  echo "$row: against the shipped 100-scene run, on the same tasks"
  for s in val holdout test; do
    scene_store $s
    interactron evaluate --checkpoint "runs/scenes/$row" --store $S "${other[@]}" \
      --against "checkpoints/cpu/$method" > "runs/scenes/$row.vs100.$s.txt" 2>&1
    echo "$s: $(grep 'gain over' "runs/scenes/$row.vs100.$s.txt" | sed 's/.*tasks: //')"
  done
done
