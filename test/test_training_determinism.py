"""The same training command gives the same weights whatever the CPU's numerical kernels.

BLAS libraries pick matrix kernels by CPU (OpenBLAS: Haswell, SkylakeX, Zen, ...), each
rounding a matrix product its own way, and torch picks its CPU kernels by capability (default,
AVX2, AVX-512): a training that used either would give different weights on different machines.
Both can be forced here, in a fresh process (they are read when the library loads): the run
under this CPU's own kernels and the run under OpenBLAS's Prescott kernels (SSE3, which every
x86-64 CPU runs), another thread count and torch's baseline kernels must write the same
weights, bit for bit (``models/README.md``, "Reproducibility").
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"),
                       reason="OPENBLAS_CORETYPE names x86-64 kernels"),
]

# A few thousand transitions: pi* and pi1 both learn, checkpoints are selected; enough that
# BLAS rounding changes an action (and so the weights) under the earlier numpy/torch arithmetic.
TINY = ["--seeds", "0", "--jobs", "1", "--contingency", "pi1", "--total-steps", "3000",
        "--contingency-steps", "3000", "--buffer-capacity", "1000", "--learning-starts", "500",
        "--selection-every", "1000", "--selection-episodes", "20"]

KERNELS = {
    "this CPU's kernels, 1 thread": {"OPENBLAS_NUM_THREADS": "1"},
    "Prescott kernels, 2 threads, torch baseline": {
        "OPENBLAS_CORETYPE": "Prescott", "OPENBLAS_NUM_THREADS": "2",
        "ATEN_CPU_CAPABILITY": "default"},
}


def train_digests(out: Path, env_overrides: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                        "ATEN_CPU_CAPABILITY")}
    env.update(env_overrides)
    done = subprocess.run([sys.executable, "-m", "contingency_ros.cli.train", "--out", str(out),
                           *TINY], env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    run = out / "seed0"
    digests = {str(p.relative_to(run)): json.loads(p.read_text())["weights_sha256"]
               for p in sorted(run.rglob("*.json"))}
    assert {"pi_star.json", "pi1.json", "final/pi_star.json", "final/pi1.json"} <= set(digests)
    return digests


def test_weights_do_not_depend_on_blas_or_torch_kernels_or_threads(tmp_path: Path) -> None:
    runs = {name: train_digests(tmp_path / f"run{k}", env)
            for k, (name, env) in enumerate(KERNELS.items())}
    (first_name, first), *others = runs.items()
    for name, digests in others:
        assert digests == first, f"weights differ between {first_name!r} and {name!r}"
