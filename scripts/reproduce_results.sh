#!/usr/bin/env bash
# Regenerates every result of docs/results.md from the shipped models: the evaluations'
# JSON (docs/results/*.json, with the CLI's Markdown beside each), then the tables of
# docs/results.md rendered from that JSON (scripts/render_results.py). About 6 minutes here.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
out=docs/results
mkdir -p "$out"
ev() { local name=$1; shift; .venv/bin/contingency-eval --privileged "$@" --json "$out/$name.json" | tee "$out/$name.md"; }
ev table1
ev validation --seeds 10 11 12 13
ev consistency --set belief.update=consistency
ev ties_to_pi_star --set planner.break_ties_by_progress=false
for s in 0.25 0.5 1.0; do ev "speed_noise_$s" --set "perception.speed_noise_std_mps=$s"; done
ev speed_noise_0.5_consistency --set perception.speed_noise_std_mps=0.5 --set belief.update=consistency
for s in 0.5 1.0; do ev "position_noise_$s" --set "perception.position_noise_std_m=$s"; done
ev more_targets --set targets.count=12
ev faster_targets --set targets.desired_speed_min_mps=10 --set targets.desired_speed_max_mps=12
ev slower_targets --set targets.desired_speed_min_mps=6 --set targets.desired_speed_max_mps=8
.venv/bin/python scripts/render_results.py
cp models/training_curves.png docs/img/training_curves.png
