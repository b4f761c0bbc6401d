#!/usr/bin/env bash
# Quick start, main job: set up .venv, then run the stack's main job.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
exec .venv/bin/contingency-demo "$@"
