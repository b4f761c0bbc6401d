"""Pictures of the left turn, drawn from the code's own geometry (matplotlib, Agg canvas).

``draw_scene`` draws one environment of a ``SimState``: the two roads (strips of
``lane_width_m`` per lane), lane centre lines, the ego path from ``EgoPath.pose``, the conflict
point, the conflict zone swept by the ego footprint, and every vehicle footprint as a rotated
rectangle from ``geometry.rectangle_corners`` (targets coloured by their hidden behaviour).
``draw_conflict_table`` draws the ego's s-d conflict table: for each ego arc length s the interval
of target distances d that overlaps the ego. Neither uses pyplot, so nothing here touches global
matplotlib state or needs a display.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon, Rectangle

from .geometry import rectangle_corners
from .perception import Perception
from .simulator import AGGRESSIVE, COOPERATIVE, SimState, Simulator

EGO_COLOUR = "#1f5fbf"
BEHAVIOUR_COLOUR = {COOPERATIVE: "#2e9e44", AGGRESSIVE: "#d62728"}
BEHAVIOUR_NAME = {COOPERATIVE: "cooperative target", AGGRESSIVE: "aggressive target"}
ROAD_COLOUR = "#b8b8b8"
ZONE_COLOUR = "#f7c98b"
PATH_COLOUR = "#1f5fbf"
OCCLUDER_COLOUR = "#5a5a5a"
SEEN_COLOUR = "#17becf"
UNSEEN_COLOUR = "#9467bd"
DIVIDER_COLOUR = "#e8b400"


def new_figure(ncols: int = 1, width_in: float = 6.0, height_in: float = 8.0,
               width_ratios: list[float] | None = None) -> tuple[Figure, list[Axes]]:
    """A figure on an Agg canvas with ``ncols`` side-by-side axes."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, ncols, squeeze=False,
                        gridspec_kw={"width_ratios": width_ratios} if width_ratios else None)
    return fig, [ax for ax in axes[0]]


def save_figure(fig: Figure, path: str | Path, dpi: int = 130) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi)
    return p


def _own_axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    _, axes = new_figure()
    return axes[0]


def default_view(sim: Simulator) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) in metres: the whole ego path plus the oncoming approach."""
    path = sim.path
    x, y, _ = path.pose(np.linspace(0.0, path.goal_s_m, 200))
    margin = sim.scenario.vehicles.length_m + 2.0
    x_min = float(x.min()) - margin
    x_max = float(x.max()) + margin + path.lane_width_m
    y_min = float(y.min()) - margin
    _, cy = path.conflict_point
    y_max = cy + sim.scenario.targets.cooperative.yield_range_m + 2.0 * margin
    return x_min, x_max, y_min, y_max


def swept_footprints(sim: Simulator, s_from: float, s_to: float,
                     step_m: float = 0.25) -> list[np.ndarray]:
    """Ego footprints (4, 2) at arc lengths from ``s_from`` to ``s_to``."""
    length, width = sim.scenario.vehicles.length_m, sim.scenario.vehicles.width_m
    n = max(2, math.ceil((s_to - s_from) / step_m) + 1)
    s = np.linspace(s_from, s_to, n)
    x, y, h = sim.path.pose(s)
    return [rectangle_corners(float(x[k]), float(y[k]), float(h[k]), length, width)
            for k in range(n)]


def _draw_roads(ax: Axes, sim: Simulator, view: tuple[float, float, float, float]) -> None:
    w = sim.path.lane_width_m
    x_min, x_max, y_min, y_max = view
    # North-south road: southbound lane x in [-w, 0] (targets), northbound [0, w] (ego start).
    ax.add_patch(Rectangle((-w, y_min), 2 * w, y_max - y_min, facecolor=ROAD_COLOUR,
                           edgecolor="none", zorder=0))
    # East-west road: westbound lane y in [0, w] (ego exit), eastbound [-w, 0].
    ax.add_patch(Rectangle((x_min, -w), x_max - x_min, 2 * w, facecolor=ROAD_COLOUR,
                           edgecolor="none", zorder=0))
    # Road edges and the yellow dividers between opposing lanes, interrupted by the crossing.
    Segment = list[tuple[float, float]]
    edges: list[Segment] = []
    dividers: list[Segment] = []
    for c in (-w, 0.0, w):
        arms = [[(c, y_min), (c, -w)], [(c, w), (c, y_max)],
                [(x_min, c), (-w, c)], [(w, c), (x_max, c)]]
        (dividers if c == 0.0 else edges).extend(arms)
    ax.add_collection(LineCollection(edges, colors="#6b6b6b", linewidths=1.0, zorder=1))
    ax.add_collection(LineCollection(dividers, colors=DIVIDER_COLOUR, linewidths=1.2,
                                     zorder=1))
    # Lane centre lines: the lines the vehicles' centres follow on the straight roads.
    centres: list[Segment] = []
    for c in (-w / 2.0, w / 2.0):
        centres += [[(c, y_min), (c, y_max)], [(x_min, c), (x_max, c)]]
    ax.add_collection(LineCollection(centres, colors="white", linewidths=0.9,
                                     linestyles=(0, (4, 4)), zorder=2))


def _vehicle(ax: Axes, corners: np.ndarray, colour: str, zorder: float,
             edge: str = "black", linewidth: float = 0.8) -> None:
    ax.add_patch(Polygon(corners, closed=True, facecolor=colour, edgecolor=edge,
                         linewidth=linewidth, zorder=zorder))


def _draw_sensing(ax: Axes, sim: Simulator, ex: float, ey: float,
                  view: tuple[float, float, float, float],
                  handles: list[Patch | Line2D]) -> None:
    """The scenario's occluders, and which stretch of the oncoming lane's centre line the ego
    at (ex, ey) sees (``Perception.covers``); nothing where the sensors see everything."""
    perception = Perception(sim)
    if not perception.limited:
        return
    cfg = sim.scenario.perception
    for occluder in cfg.occluders:
        ax.add_patch(Polygon(np.asarray(occluder.polygon_m)[:-1], closed=True,
                             facecolor=OCCLUDER_COLOUR, edgecolor="black", linewidth=0.8,
                             zorder=4))
    if cfg.occluders:
        handles.append(Patch(facecolor=OCCLUDER_COLOUR, edgecolor="black",
                             label="occluder (" + ", ".join(o.name for o in cfg.occluders)
                             + ")"))
    _, _, y_min, y_max = view
    lane_x = sim.path.target_lane_x_m
    ys = np.arange(y_min, y_max + 0.25, 0.25)
    seen = perception.covers(np.array([ex]), np.array([ey]), np.full((1, ys.size), lane_x),
                             ys[None, :])[0]
    if cfg.sensing_range_m is not None:
        ax.add_patch(Circle((ex, ey), cfg.sensing_range_m, fill=False, edgecolor=SEEN_COLOUR,
                            linestyle=(0, (3, 3)), linewidth=0.9, zorder=4))
    for flag, colour, style in ((True, SEEN_COLOUR, "-"), (False, UNSEEN_COLOUR, ":")):
        y = np.where(seen == flag, ys, np.nan)
        ax.plot(np.full_like(y, lane_x), y, color=colour, linewidth=3.0, linestyle=style,
                alpha=0.8, zorder=4.5)
    handles.append(Line2D([], [], color=SEEN_COLOUR, linewidth=3.0,
                          label="oncoming lane the ego sees" + (
                              f" (range {cfg.sensing_range_m:g} m: dashed circle)"
                              if cfg.sensing_range_m is not None else "")))
    handles.append(Line2D([], [], color=UNSEEN_COLOUR, linewidth=3.0, linestyle=":",
                          label="oncoming lane it cannot see"))


def draw_scene(sim: Simulator, state: SimState, index: int = 0, ax: Axes | None = None,
               show_zone: bool = True, *,
               view: tuple[float, float, float, float] | None = None,
               title: str | None = None, label_targets: bool = True) -> Axes:
    """Draw environment ``index`` of ``state`` in world coordinates (metres, x east, y north).

    Targets are coloured by their hidden behaviour (a picture for people, not for the ego);
    a cooperative target yielding right now has a thick outline. Targets outside ``view`` are
    counted in a note at the top edge. Returns the axes drawn on.
    """
    ax = _own_axes(ax)
    path = sim.path
    sc = sim.scenario
    length, width = sc.vehicles.length_m, sc.vehicles.width_m
    view = default_view(sim) if view is None else view
    x_min, x_max, y_min, y_max = view
    _draw_roads(ax, sim, view)

    handles: list[Patch | Line2D] = []
    if show_zone:
        zone = swept_footprints(sim, sim.table.zone_enter_s_m, sim.table.zone_exit_s_m)
        ax.add_collection(PolyCollection(zone, facecolors=ZONE_COLOUR, edgecolors="none",
                                         zorder=1.5))
        handles.append(Patch(facecolor=ZONE_COLOUR,
                             label="conflict zone (ego footprint swept over "
                                   f"s = {sim.table.zone_enter_s_m:.1f}-"
                                   f"{sim.table.zone_exit_s_m:.1f} m)"))

    s_all = np.linspace(0.0, path.goal_s_m, 400)
    px, py, _ = path.pose(s_all)
    ax.plot(px, py, color=PATH_COLOUR, linewidth=1.4, linestyle="-", zorder=3)
    handles.append(Line2D([], [], color=PATH_COLOUR, linewidth=1.4,
                          label=f"ego path (goal at s = {path.goal_s_m:.1f} m)"))
    gx, gy, _ = path.pose(np.array([path.goal_s_m]))
    ax.plot([gx[0]], [gy[0]], marker="|", markersize=14, color=PATH_COLOUR, zorder=3)
    cx, cy = path.conflict_point
    ax.plot([cx], [cy], marker="X", markersize=9, color="black", zorder=6, linestyle="none")
    handles.append(Line2D([], [], marker="X", color="black", linestyle="none", markersize=8,
                          label=f"conflict point (ego s = {path.conflict_s_m:.1f} m)"))

    # Ego.
    es = float(state.ego_s_m[index])
    ex, ey, eh = path.pose(np.array([es]))
    _vehicle(ax, rectangle_corners(float(ex[0]), float(ey[0]), float(eh[0]), length, width),
             EGO_COLOUR, zorder=5)
    handles.append(Patch(facecolor=EGO_COLOUR, edgecolor="black",
                         label=f"ego (s = {es:.1f} m, v = {state.ego_v_mps[index]:.1f} m/s)"))
    _draw_sensing(ax, sim, float(ex[0]), float(ey[0]), view, handles)

    # Targets, heading south along the oncoming lane.
    d = state.target_d_m[index]
    v = state.target_v_mps[index]
    beh = state.behaviour[index]
    yielding = sim.cooperative_yielding(state)[index]
    tx, ty = path.target_centre(d)
    hidden_beyond = 0
    for i in range(state.target_count):
        if ty[i] - length / 2.0 > y_max:
            hidden_beyond += 1
            continue
        if ty[i] + length / 2.0 < y_min:
            continue
        b = int(beh[i])
        _vehicle(ax, rectangle_corners(float(tx[i]), float(ty[i]), -math.pi / 2.0, length,
                                       width),
                 BEHAVIOUR_COLOUR[b], zorder=5, linewidth=2.4 if yielding[i] else 0.8)
        if label_targets and y_min < ty[i] < y_max:
            ax.annotate(f"{i}: {v[i]:.1f} m/s", (float(tx[i]) - width / 2.0, float(ty[i])),
                        xytext=(-4, 0), textcoords="offset points", ha="right", va="center",
                        fontsize=7, zorder=7)
    for b in (COOPERATIVE, AGGRESSIVE):
        handles.append(Patch(facecolor=BEHAVIOUR_COLOUR[b], edgecolor="black",
                             label=f"{BEHAVIOUR_NAME[b]} ({int((beh == b).sum())})"))
    if yielding.any():
        handles.append(Patch(facecolor="white", edgecolor="black", linewidth=2.4,
                             label="yielding now"))
    if hidden_beyond:
        far = float(d[ty - length / 2.0 > y_max].max())
        ax.annotate(f"↑ {hidden_beyond} more target(s) up to d = {far:.0f} m",
                    (path.target_lane_x_m, y_max), xytext=(0, -4), textcoords="offset points",
                    ha="center", va="top", fontsize=7, zorder=7,
                    bbox={"boxstyle": "round,pad=0.2", "facecolor": "white", "alpha": 0.8})

    ax.set_xlim(x_min, x_max)
    ax.set_ylim(y_min, y_max)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    t = float(state.decision_index[index]) * sc.timing.decision_dt_s
    ax.set_title(title if title is not None else f"left turn at t = {t:.1f} s")
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.07), fontsize=8,
              framealpha=0.9, ncol=1)
    return ax


def draw_conflict_table(sim: Simulator, ax: Axes | None = None,
                        state: SimState | None = None, index: int = 0,
                        history: Sequence[SimState] | None = None) -> Axes:
    """The ego's s-d conflict table: for each ego arc length s, the target distances d whose
    footprint overlaps the ego's (shaded). With ``state``, its ego s and target d are marked;
    with ``history`` (states of one episode over time), each target's path in (ego s, d) is
    drawn: an episode collides exactly when such a path enters the shaded zone."""
    ax = _own_axes(ax)
    table = sim.table
    path = sim.path
    n = table.d_lo_m.size
    s = np.arange(n) * table.ds_m
    occupied = np.isfinite(table.d_lo_m)
    lo = np.where(occupied, table.d_lo_m, np.nan)
    hi = np.where(occupied, table.d_hi_m, np.nan)
    ax.fill_between(s, lo, hi, where=occupied, step="post", color=ZONE_COLOUR,
                    edgecolor="#c77c1a", linewidth=0.8, label="collision: overlap of footprints")
    marks = [
        (table.zone_enter_s_m, f"zone entered, s = {table.zone_enter_s_m:.2f} m", ":"),
        (path.conflict_s_m, f"conflict point, s = {path.conflict_s_m:.2f} m", "--"),
        (table.zone_exit_s_m, f"zone left, s = {table.zone_exit_s_m:.2f} m", ":"),
        (path.goal_s_m, f"goal, s = {path.goal_s_m:.2f} m", "-"),
    ]
    for x, label, style in marks:
        ax.axvline(x, color="#444444", linestyle=style, linewidth=1.0, label=label)
    front = float(np.nanmax(hi))
    ax.axhline(table.clear_d_m, color="#2e6fa7", linestyle="-.", linewidth=1.0,
               label=f"target clear below d = {table.clear_d_m:.2f} m")
    ax.axhline(front, color="#7a3fa0", linestyle="-.", linewidth=1.0,
               label=f"zone front, d = {front:.2f} m")
    ax.axhline(0.0, color="black", linewidth=0.5)
    y_lo, y_hi = table.clear_d_m - 6.0, front + 15.0
    if history:
        es_t = np.array([float(h.ego_s_m[index]) for h in history])
        d_t = np.array([h.target_d_m[index] for h in history])           # [T, N]
        beh = history[-1].behaviour[index]
        for i in range(d_t.shape[1]):
            ax.plot(es_t, d_t[:, i], color=BEHAVIOUR_COLOUR[int(beh[i])], linewidth=1.0,
                    alpha=0.8, marker=".", markersize=3)
        ax.plot([], [], color="#555555", marker=".", label="targets' paths in (ego s, d)")
    if state is not None:
        es = float(state.ego_s_m[index])
        for i in range(state.target_count):
            di = float(state.target_d_m[index, i])
            if y_lo < di < y_hi:
                b = int(state.behaviour[index, i])
                ax.plot([es], [di], marker="s", markersize=6, linestyle="none",
                        color=BEHAVIOUR_COLOUR[b], markeredgecolor="black")
        ax.axvline(es, color=EGO_COLOUR, linewidth=1.2, label=f"ego now, s = {es:.1f} m")
    ax.set_xlim(0.0, path.goal_s_m + 1.0)
    ax.set_ylim(y_lo, y_hi)
    ax.set_xlabel("ego arc length s [m]")
    ax.set_ylabel("target distance to the conflict point d [m]")
    ax.set_title("conflict table: colliding d for each ego s")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.07), fontsize=8, framealpha=0.9,
              ncol=2)
    ax.grid(True, linewidth=0.3, alpha=0.5)
    return ax
