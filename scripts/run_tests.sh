#!/usr/bin/env bash
# Quick start, tests: set up .venv, lint, type-check, then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
.venv/bin/ruff check contingency_ros contingency_testing sim_node policy_nodes planner_node recorder_node viewer_node test bench scripts
.venv/bin/mypy
exec .venv/bin/python -m pytest -q "$@"
