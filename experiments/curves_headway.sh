#!/bin/bash
# Learning curves of the headway-protocol runs (sections 8, 14-16): training episodes (epsilon-greedy) of
# ours, ours_aff, dqn_rec, dqn_rec_aff, 3 seeds each, per scenario. Run from the repository root.
set -e
declare -A SRC=(
  [intersection5/ours]=runs/hw/ours_hw10 [intersection5/ours_aff]=runs/spd/i5_hw
  [intersection5/dqn_rec]=runs/rec/i5 [intersection5/dqn_rec_aff]=runs/rec/i5_aff
  [roundabout/ours]=runs/rec/rb_ours [roundabout/ours_aff]=runs/spd/rb_hw
  [roundabout/dqn_rec]=runs/rec/rb [roundabout/dqn_rec_aff]=runs/spd/rb_hw_rec
)
rm -rf runs/curves_hw
for key in "${!SRC[@]}"; do
  for s in 0 1 2; do
    f=${SRC[$key]}/seed$s/episodes.csv
    [ -f "$f" ] || continue
    mkdir -p runs/curves_hw/$key/seed$s && cp "$f" runs/curves_hw/$key/seed$s/
  done
done
for m in success crash; do
  python -m evaluation.curves --runs runs/curves_hw --metric $m --out docs/results/agents/curves_hw_$m.png
done
