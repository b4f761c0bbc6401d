#!/usr/bin/env bash
# Creates (or refreshes) the project's virtual environment in .venv with everything the
# library, the ROS 2 nodes, the tests and the benchmarks need. Idempotent; prints little.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.installed-$(cat setup.py scripts/setup_env.sh | sha256sum | cut -c1-16)
if [ ! -f "$stamp" ]; then
  echo "setting up .venv (first run: about 2 minutes)..." >&2
  .venv/bin/python -m pip install -q --upgrade pip 2>&1 | grep -v 'is ignored' >&2 || true
  # Every extra: the ROS wheels, training (torch, pinned in setup.py to the CPU build on
  # local disk; an unpinned torch pulls a CUDA build) and plotting, the tests, the benchmarks.
  # view: foxglove-sdk for viewer_node (contingency-stack --view).
  # baselines: pomdp-py for contingency-eval --controllers pomcp.
  # (The filtered lines are pip's notes about index folders of this machine's pip config.)
  .venv/bin/python -m pip install -q -e '.[ros,train,plot,test,bench,view,sumo,baselines]' 2>&1 | grep -v 'is ignored' >&2 || true
  .venv/bin/python -c "import contingency_ros, torch, gymnasium, matplotlib, numba, rclpy, foxglove, pomdp_py" || {
    echo "setup failed: see pip output above" >&2; exit 1; }
  rm -f .venv/.installed-*
  touch "$stamp"
fi
# The interface package contingency_msgs (CMake, into .venv); its own stamp makes it a no-op
# (~0.1 s) when nothing changed.
bash scripts/build_msgs.sh
