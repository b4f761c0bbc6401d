#!/usr/bin/env bash
# Regenerates every result of docs/results.md and docs/deviations.md from the trained runs
# (models/runs, models/paper_literal, models/variants; scripts/train_models.sh trains them):
# the evaluations' JSON (docs/results/*.json, with the CLI's Markdown beside each), then every
# table of both documents rendered from that JSON (scripts/render_results.py). Each evaluation
# drives every training run on the same episodes. About 30 minutes here.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
out=docs/results
mkdir -p "$out"
ev() {   # name, then contingency-eval arguments
  local name=$1; shift
  .venv/bin/contingency-eval "$@" --json "$out/$name.json" | tee "$out/$name.md"
}
runs=(--runs models/runs)
ev table1 "${runs[@]}" --privileged
ev validation "${runs[@]}" --seeds 10 11 12 13
ev final_weights "${runs[@]}" --final-weights
if [ -f models/paper_literal/runs.json ]; then ev paper_literal --runs models/paper_literal --paper-literal; fi
ev consistency "${runs[@]}" --set belief.update=consistency
ev ties_to_pi_star "${runs[@]}" --set planner.break_ties_by_progress=false
for v in penalty_phase_episode single_gamma; do
  if [ -f "models/variants/$v/runs.json" ]; then ev "$v" --runs "models/variants/$v"; fi
done
ev speed_noise_0.5_consistency "${runs[@]}" --set perception.speed_noise_std_mps=0.5 --set belief.update=consistency
for s in 0.25 0.5 1.0; do ev "speed_noise_$s" "${runs[@]}" --privileged --set "perception.speed_noise_std_mps=$s"; done
for s in 0.5 1.0; do ev "position_noise_$s" "${runs[@]}" --privileged --set "perception.position_noise_std_m=$s"; done
ev more_targets "${runs[@]}" --privileged --set targets.count=12
ev faster_targets "${runs[@]}" --privileged --set targets.desired_speed_min_mps=10 --set targets.desired_speed_max_mps=12
ev slower_targets "${runs[@]}" --privileged --set targets.desired_speed_min_mps=6 --set targets.desired_speed_max_mps=8
# The world-only conditions and the SUMO world (docs/results/worlds/; about 25 minutes more).
.venv/bin/python scripts/evaluate_worlds.py
# The time-margin rule on the same episodes of every world (added to those tables).
.venv/bin/python scripts/evaluate_worlds.py --controllers time_margin --out docs/results/worlds_time_margin
# What the sensors cannot see: ranges and the occluded corner (docs/results/sensing/; ~10 min).
.venv/bin/python scripts/evaluate_worlds.py --group sensing
.venv/bin/python scripts/evaluate_worlds.py --group sensing --controllers time_margin --out docs/results/sensing_time_margin
# Success against compute: the baselines and H-control (docs/results/baselines*.json, docs/img/;
# about 8 and 14 minutes).
.venv/bin/python bench/baselines.py
.venv/bin/python bench/baselines.py --world sumo --pomcp-configs 100 100 100
.venv/bin/python scripts/render_results.py
