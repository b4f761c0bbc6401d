"""Training curves as in the paper's Fig. 3: (a) score per policy without R_pen, (b) the
trajectory metric M of each policy against pi*'s latest buffer samples (pi2_rbinit's: against
the nearer of pi*'s and pi1_rbinit's)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

COLOURS = {"pi_star": "tab:blue", "pi1": "tab:orange", "pi1_rbinit": "tab:green",
           "pi2_rbinit": "tab:red"}
LABELS = {"pi_star": "π*", "pi1": "π1", "pi1_rbinit": "π1 + replay-buffer init.",
          "pi2_rbinit": "π2 + replay-buffer init. (M to the nearer of π*, π1 + init.)"}


def read_curves(path: Path) -> dict[str, dict[str, np.ndarray]]:
    rows: dict[str, dict[str, list[float]]] = {}
    with path.open() as f:
        for r in csv.DictReader(f):
            d = rows.setdefault(r["policy"], {"step": [], "score": [], "metric": [],
                                              "success": []})
            d["step"].append(float(r["policy_steps"]))
            d["score"].append(float(r["score"]))
            d["metric"].append(float(r["metric"]))
            d["success"].append(1.0 if r["success"] == "True" else 0.0)
    return {k: {f: np.asarray(v) for f, v in d.items()} for k, d in rows.items()}


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    if y.size < window:
        return y
    kernel = np.ones(window) / window
    return np.convolve(y, kernel, mode="valid")


def plot_curves(csv_path: Path, png_path: Path, window: int = 100) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = read_curves(csv_path)
    fig, (ax_a, ax_b) = plt.subplots(1, 2, figsize=(12, 4.2))
    for name, d in curves.items():
        steps = d["step"][window - 1:] if d["step"].size >= window else d["step"]
        kw = {"color": COLOURS.get(name), "label": LABELS.get(name, name)}
        ax_a.plot(steps, _smooth(d["score"], window), **kw)
        ax_b.plot(steps, _smooth(d["metric"], window), **kw)
    ax_a.set_title("(a) training score (R only, without R_pen)")
    ax_a.set_xlabel("environment steps of the policy")
    ax_a.set_ylabel(f"episode score, mean of {window} episodes")
    ax_b.set_title("(b) trajectory metric M(τ, E[τ_π*])")
    ax_b.set_xlabel("environment steps of the policy")
    ax_b.set_ylabel("L1 distance of ego-speed densities")
    for ax in (ax_a, ax_b):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return png_path
