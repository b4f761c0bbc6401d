#!/usr/bin/env bash
# Trains every policy the results use, on this machine's cores (two processes at a time):
#   models/runs/seed{0..4}        five independent runs with the defaults (about 20 min here)
#   models/                       the shipped policies: run seed0, by a rule fixed before any
#                                 evaluation (the first seed), copied
#   models/paper_literal/seed*    the paper-literal setting (contingency-train --paper-literal)
#   models/variants/<name>/seed*  one departure from the paper undone each (docs/deviations.md)
# Then scripts/reproduce_results.sh evaluates them. Pass a stage name to run only it:
# runs, ship, paper_literal, variants.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
seeds=(0 1 2 3 4)
train() { .venv/bin/contingency-train --seeds "${seeds[@]}" "$@"; }
stage=${1:-all}
if [[ $stage == all || $stage == runs ]]; then train --out models/runs; fi
if [[ $stage == all || $stage == runs || $stage == ship ]]; then
  for f in pi_star pi1 pi1_rbinit pi2_rbinit; do
    cp "models/runs/seed0/$f.safetensors" "models/runs/seed0/$f.json" models/
  done
  cp models/runs/seed0/{training_curves.png,selection.csv} models/
  cp models/training_curves.png docs/img/training_curves.png
fi
if [[ $stage == all || $stage == paper_literal ]]; then
  train --paper-literal --out models/paper_literal
fi
if [[ $stage == all || $stage == variants ]]; then
  seeds=(0 1 2)   # three runs per variant, of the paper's pair (docs/deviations.md measures it)
  pair=(--contingency pi1 pi1_rbinit)
  train "${pair[@]}" --penalty-phase episode --out models/variants/penalty_phase_episode
  train "${pair[@]}" --contingency-gamma 0.95 --out models/variants/single_gamma
fi
