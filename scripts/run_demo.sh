#!/usr/bin/env bash
# Quick start, main job: set up .venv, then run the ROS 2 stack (sim, two policy nodes, planner,
# as separate processes over DDS) for 20 episodes and print the summary. Options go to
# contingency-stack (see --help), e.g. --episodes 50 --seed 3 --mode realtime --bags bags/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
if [ "$#" -eq 0 ]; then set -- --episodes 20; fi
exec .venv/bin/contingency-stack "$@"
