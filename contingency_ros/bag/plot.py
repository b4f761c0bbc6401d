"""One episode as a picture: speeds, the targets' approach to the conflict point, the belief
p(aggressive) per target and the planner's choice, against sim time, with the end of the
episode (the collision instant, leaving the intersection, or the time-out) marked on every
panel. Targets keep one colour throughout (by track id); solid lines are aggressive targets,
dashed ones cooperative (the truth, which the planner does not see); a target's lines break
where the sensors did not report it or the planner did not track it."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

from .episode import EpisodeTrace

END_STYLE = {"collision": ("tab:red", "collision"), "success": ("tab:green", "left the "
             "intersection"), "timeout": ("tab:gray", "time-out")}


def plot_episode(tr: EpisodeTrace, out: str | Path, dpi: int = 110) -> Path:
    """Draw ``tr`` into ``out`` (PNG, SVG or PDF by its suffix); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = tr.start_time_s if tr.start_time_s is not None else (
        tr.scenes[0].t_s if tr.scenes else 0.0)
    n_targets = max([len(tr.target_ids), *(len(s.target_v_mps) for s in tr.scenes),
                     *(len(d.belief) for d in tr.decisions)])
    ids = [tr.target_ids[i] if i < len(tr.target_ids) else i for i in range(n_targets)]
    mu = tr.mu or []
    cmap = plt.get_cmap("tab10" if n_targets <= 10 else "tab20")
    colours = [cmap(i % cmap.N) for i in range(n_targets)]

    fig, axes = plt.subplots(4, 1, figsize=(10, 10.5), sharex=True,
                             gridspec_kw={"height_ratios": [3, 3, 2.4, 2]})
    ax_v, ax_d, ax_b, ax_p = axes
    score = f"{tr.score:.2f}" if tr.score is not None else "?"
    mu_text = "".join("A" if b else "c" for b in mu) if mu else "?"
    fig.suptitle(f"episode {tr.episode} (seed {tr.seed}): {tr.outcome} after "
                 f"{tr.steps if tr.steps is not None else len(tr.decisions)} decisions, "
                 f"score {score}    true μ = {mu_text} (A aggressive, c cooperative)",
                 fontsize=11)

    ts = [s.t_s - t0 for s in tr.scenes]

    def style(i: int) -> str:
        return "-" if i < len(mu) and mu[i] else "--"

    # speeds
    for i in range(n_targets):
        ax_v.plot(ts, [s.target_v_mps[i] if i < len(s.target_v_mps) else math.nan
                       for s in tr.scenes], style(i), color=colours[i], lw=1.2,
                  label=f"target {ids[i]} ({'A' if i < len(mu) and mu[i] else 'c'})")
    ax_v.plot(ts, [s.ego_v_mps for s in tr.scenes], color="black", lw=2.6, label="ego")
    ax_v.set_ylabel("speed [m/s]")
    ax_v.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax_v.grid(alpha=0.3)

    # distance to the conflict point
    for i in range(n_targets):
        ax_d.plot(ts, [s.target_d_m[i] if i < len(s.target_d_m) else math.nan
                       for s in tr.scenes], style(i), color=colours[i], lw=1.2)
    ax_d.axhline(0.0, color="black", lw=0.8)
    ax_d.set_ylabel("target distance before\nthe conflict point [m]")
    ax_d.set_ylim(-30, 90)
    ax_d.grid(alpha=0.3)
    ego_s = ax_d.twinx()
    ego_s.plot(ts, [s.ego_s_m for s in tr.scenes], color="black", lw=2.0, alpha=0.6)
    ego_s.set_ylabel("ego arc length [m] (grey)")

    # belief
    dts = [(d.t_s - t0) if d.t_s == d.t_s else math.nan for d in tr.decisions]
    for i in range(max((len(d.belief) for d in tr.decisions), default=0)):
        ax_b.plot(dts, [d.belief[i] if i < len(d.belief) else math.nan for d in tr.decisions],
                  style(i), color=colours[i % max(1, len(colours))] if colours else None,
                  marker=".", ms=4, lw=1.2)
    ax_b.set_ylabel("belief\np(aggressive)")
    ax_b.set_ylim(-0.05, 1.05)
    ax_b.grid(alpha=0.3)

    # the planner: estimated collision rate per policy, chosen policy shaded
    names = sorted({n for d in tr.decisions for n in d.collision_rate})
    every = sorted(set(names) | {d.chosen for d in tr.decisions})
    pcolours = {n: plt.get_cmap("Set2")(k % 8) for k, n in enumerate(every)}
    for n in names:
        ax_p.plot(dts, [d.collision_rate.get(n, math.nan) for d in tr.decisions],
                  marker="o", ms=3, lw=1.4, color=pcolours[n], label=f"{n}")
    top = max([0.1] + [1.2 * r for d in tr.decisions for r in d.collision_rate.values()
                       if r == r])
    top = min(top, 1.05)
    band = 0.14 * top           # the chosen policy: a strip under the rates
    step = _decision_step(dts)
    for d, t in zip(tr.decisions, dts, strict=True):
        if t == t:
            ax_p.broken_barh([(t, step)], (-1.1 * band, band), color=pcolours[d.chosen], lw=0)
    for name in sorted({d.chosen for d in tr.decisions}):
        ax_p.plot([], [], lw=8, color=pcolours[name], label=f"chosen: {name}")
    ax_p.set_ylabel("planner: estimated\ncollision rate")
    ax_p.set_ylim(-1.2 * band, top)
    ax_p.axhline(0.0, color="black", lw=0.6)
    ax_p.set_xlabel("sim time since the episode's start [s]")
    ax_p.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax_p.grid(alpha=0.3)

    # the end of the episode
    end = tr.end_time_s
    if end is None and tr.outcome in END_STYLE and tr.scenes:
        end = tr.scenes[-1].t_s
    if end is not None and tr.outcome in END_STYLE:
        colour, text = END_STYLE[tr.outcome]
        for ax in axes:
            ax.axvline(end - t0, color=colour, lw=2.0, ls=":")
        ax_v.annotate(f"{text}\nt = {end - t0:.2f} s", xy=(end - t0, 1.0),
                      xycoords=("data", "axes fraction"), xytext=(-6, -4),
                      textcoords="offset points", ha="right", va="top", color=colour,
                      fontsize=9, fontweight="bold")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _decision_step(ts: list[float]) -> float:
    good = [b - a for a, b in itertools.pairwise(ts) if b == b and a == a and b > a]
    return min(good) if good else 0.5
