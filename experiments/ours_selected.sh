#!/usr/bin/env bash
# `ours` retrained on the published cpu run's recipe and VAE, with the baselines profile's snapshot selection, so
# that its rows compare with the re-run SAC-AE / CURL rows under one protocol (docs/results/pixel-baselines.md).
# The cpu run's configs and VAE left the tree after commit 61f5455; this script takes them from there.
# Run from the repository root; about 25 min on the 2-core machine of 2026-12-24. Outputs under runs/ours_sel/.
set -eu
PY=${PY:-.venv/bin/python}
OUT=runs/ours_sel
mkdir -p $OUT/vae/rec_plan_pred $OUT/configs
git show 61f5455:docs/results/reproduce/cpu/vae/rec_plan_pred/vae.pt > $OUT/vae/rec_plan_pred/vae.pt
for sc in roundabout intersection5; do for s in 0 1 2; do
  git show 61f5455:docs/results/reproduce/cpu/rl/$sc/ours/seed$s/config.yaml > $OUT/configs/${sc}_$s.yaml
done; done
one() {  # scenario seed: train (keeping 5 snapshots), then choose one on validation seeds as the pipeline does
  out=$OUT/rl/$1/ours/seed$2
  $PY -m training.train --config $OUT/configs/$1_$2.yaml --out $out --set vae_dir=$OUT/vae --set keep_snapshots=5 \
      --no-progress > $OUT/train_$1_$2.log 2>&1
  $PY -m evaluation.select --run $out --vehicles 10,50,100 --episodes 20 --workers 1 --no-progress > $OUT/select_$1_$2.log 2>&1
}
export -f one; export PY OUT
printf "roundabout 0\nroundabout 1\nroundabout 2\nintersection5 0\nintersection5 1\nintersection5 2\n" | xargs -P 2 -L 1 bash -c 'one $0 $1'
for sc in roundabout intersection5; do
  ag=$([ $sc = roundabout ] && echo 0.2 || echo 0.5)
  $PY -m evaluation.evaluate $(for s in 0 1 2; do echo --policy $OUT/rl/$sc/ours/seed$s/policy_selected.pt --label ours_selected; done) \
      --seeds-as-runs --scenario $sc --aggressive $ag --runs 3 --episodes 30 --references none --workers 2 --no-progress \
      --out $OUT/eval/$sc
done
