#!/usr/bin/env bash
# Regenerates every figure of docs/results.md from the shipped models (about 2 minutes here, after training).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
out=docs/results
mkdir -p "$out"
ev=.venv/bin/contingency-eval
$ev --json "$out/table1.json" | tee "$out/table1.md"
$ev --seeds 10 11 12 13 --json "$out/validation.json" | tee "$out/validation.md"
$ev --set planner.break_ties_by_progress=false --controllers hcontrol hcontrol_rbinit \
    --json "$out/ties_to_pi_star.json" | tee "$out/ties_to_pi_star.md"
$ev --set targets.count=12 --json "$out/more_targets.json" | tee "$out/more_targets.md"
$ev --set targets.desired_speed_min_mps=10 --set targets.desired_speed_max_mps=12 \
    --json "$out/faster_targets.json" | tee "$out/faster_targets.md"
$ev --set targets.desired_speed_min_mps=6 --set targets.desired_speed_max_mps=8 \
    --json "$out/slower_targets.json" | tee "$out/slower_targets.md"
$ev --set observation.target_speed_noise_std_mps=0.5 \
    --json "$out/speed_noise.json" | tee "$out/speed_noise.md"
$ev --set observation.target_speed_noise_std_mps=0.5 --set belief.speed_tolerance_mps=1.0 \
    --json "$out/speed_noise_tolerance.json" | tee "$out/speed_noise_tolerance.md"
cp models/training_curves.png docs/img/training_curves.png
