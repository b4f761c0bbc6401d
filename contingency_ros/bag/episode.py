"""Episodes as the bag tells them: the sim's start and end events (seed, true behaviours μ,
outcome, score, steps), the scene at every decision (ego and target speeds and positions) and
the planner's decisions (chosen policy, source, belief p(aggressive) per target, estimated
collision rate per policy). ``summary`` prints it; ``plot`` draws it.

Topic names and message layouts are the stack's (docs/runtime.md); they are repeated here
because this library never imports the ROS glue (a test checks they agree).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .decode import Decoders
from .errors import BagError
from .labels import parse_label
from .reader import inspect, iter_messages

EPISODE_TOPIC = "/sim/episode"
SCENE_TOPIC = "/sim/scene"
DECISION_TOPIC = "/planner/decision"
COMMAND_TOPIC = "/planner/command"
EPISODE_TOPICS = (EPISODE_TOPIC, SCENE_TOPIC, DECISION_TOPIC, COMMAND_TOPIC)


@dataclass(frozen=True)
class SceneSample:
    decision: int
    t_s: float                      # sim time of the scene (header.stamp)
    ego_s_m: float                  # arc length along the ego's path
    ego_v_mps: float
    target_d_m: tuple[float, ...]   # distance before the conflict point
    target_v_mps: tuple[float, ...]


@dataclass(frozen=True)
class DecisionRecord:
    decision: int
    t_s: float
    chosen: str
    source: str
    belief: tuple[float, ...]           # p(aggressive) per target
    collision_rate: dict[str, float]    # per policy name
    compute_ms: float | None
    accel_mps2: float | None


@dataclass
class EpisodeTrace:
    episode: int
    start: dict[str, Any] | None = None
    end: dict[str, Any] | None = None
    scenes: list[SceneSample] = field(default_factory=list)
    decisions: list[DecisionRecord] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)

    @property
    def seed(self) -> int | None:
        for ev in (self.start, self.end):
            if ev and isinstance(ev.get("seed"), int):
                return int(ev["seed"])
        return None

    @property
    def mu(self) -> list[int] | None:
        mu = (self.start or {}).get("mu")
        return [int(x) for x in mu] if isinstance(mu, list) else None

    @property
    def outcome(self) -> str:
        return str(self.end.get("outcome")) if self.end else "unfinished"

    @property
    def steps(self) -> int | None:
        v = (self.end or {}).get("steps")
        return int(v) if isinstance(v, (int, float)) else None

    @property
    def score(self) -> float | None:
        v = (self.end or {}).get("score")
        return float(v) if isinstance(v, (int, float)) else None

    @property
    def start_time_s(self) -> float | None:
        v = (self.start or {}).get("sim_time_s")
        if isinstance(v, (int, float)):
            return float(v)
        return self.scenes[0].t_s if self.scenes else None

    @property
    def end_time_s(self) -> float | None:
        v = (self.end or {}).get("sim_time_s")
        return float(v) if isinstance(v, (int, float)) else None

    def chosen_runs(self) -> list[tuple[str, int, int]]:
        """(policy, first decision, last decision) for each run of the same choice."""
        out = []
        for name, group in itertools.groupby(self.decisions, key=lambda d: d.chosen):
            ds = [d.decision for d in group]
            out.append((name, ds[0], ds[-1]))
        return out

    @property
    def switches(self) -> int:
        return max(0, len(self.chosen_runs()) - 1)

    def sources(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for d in self.decisions:
            counts[d.source] = counts.get(d.source, 0) + 1
        return counts


def _floats(values: Any) -> tuple[float, ...]:
    return tuple(float(x) for x in (values.tolist() if hasattr(values, "tolist") else values))


def _json(obj: Any) -> dict[str, Any] | None:
    try:
        value = json.loads(obj.data)
    except (ValueError, AttributeError, TypeError):
        return None
    return value if isinstance(value, dict) else None


def load_episodes(paths: Sequence[str | Path], *, allow_truncated: bool = False,
                  ) -> list[EpisodeTrace]:
    """Every episode found in the files, merged across files, by episode index."""
    episodes: dict[int, EpisodeTrace] = {}

    def trace(k: int, path: Path) -> EpisodeTrace:
        tr = episodes.setdefault(k, EpisodeTrace(k))
        if path not in tr.files:
            tr.files.append(path)
        return tr

    for path in map(Path, paths):
        info = inspect(path)
        present = [t for t in EPISODE_TOPICS if t in {c.topic for c in info.channels.values()}]
        if not present:
            continue
        decoders = Decoders()
        for raw in iter_messages(path, present, allow_truncated=allow_truncated):
            msg = decoders.decode(raw)
            if raw.topic == EPISODE_TOPIC:
                ev = _json(msg)
                if ev is None or not isinstance(ev.get("episode"), int):
                    continue
                tr = trace(int(ev["episode"]), path)
                if ev.get("event") == "start":
                    tr.start = ev
                elif ev.get("event") == "end":
                    tr.end = ev
            elif raw.topic == SCENE_TOPIC:
                label = parse_label(msg.header.frame_id)
                if label is None or label[1] is None:
                    continue
                pos, vel = _floats(msg.position), _floats(msg.velocity)
                if not pos or len(pos) != len(vel):
                    continue
                trace(label[0], path).scenes.append(SceneSample(
                    decision=label[1],
                    t_s=msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                    ego_s_m=pos[0], ego_v_mps=vel[0], target_d_m=pos[1:],
                    target_v_mps=vel[1:]))
            elif raw.topic == DECISION_TOPIC:
                d = _json(msg)
                if d is None:
                    continue
                label = parse_label(str(d.get("label", "")))
                if label is None or label[1] is None:
                    continue
                rates = {str(p.get("name")): float(p.get("collision_rate", float("nan")))
                         for p in d.get("policies", []) if isinstance(p, dict)}
                compute = d.get("compute_time_ms", d.get("compute_ms"))
                accel = d.get("accel_mps2")
                trace(label[0], path).decisions.append(DecisionRecord(
                    decision=label[1], t_s=float(d.get("stamp_s", float("nan"))),
                    chosen=str(d.get("chosen", "?")), source=str(d.get("source", "?")),
                    belief=_floats(d.get("belief", [])), collision_rate=rates,
                    compute_ms=float(compute) if isinstance(compute, (int, float)) else None,
                    accel_mps2=float(accel) if isinstance(accel, (int, float)) else None))
    for tr in episodes.values():
        tr.scenes = sorted({s.decision: s for s in tr.scenes}.values(), key=lambda s: s.decision)
        tr.decisions = sorted({d.decision: d for d in tr.decisions}.values(),
                              key=lambda d: d.decision)
    return [episodes[k] for k in sorted(episodes)]


# ---------------------------------------------------------------------------- text summary
def _belief_text(belief: Iterable[float]) -> str:
    return " ".join("1.0" if p >= 0.995 else f"{p:.2f}"[1:] if p >= 0 else " ? "
                    for p in belief)


def _mu_text(mu: list[int] | None) -> str:
    if mu is None:
        return "?"
    letters = "".join("A" if b else "c" for b in mu)
    return f"{letters} (A = aggressive, c = cooperative)"


def format_summary(tr: EpisodeTrace, decisions: bool = True) -> list[str]:
    """Lines: the episode's header, its chosen-policy timeline, and one row per decision."""
    score = f"{tr.score:.2f}" if tr.score is not None else "?"
    steps = tr.steps if tr.steps is not None else len(tr.decisions)
    lines = [f"episode {tr.episode}  seed {tr.seed if tr.seed is not None else '?'}  "
             f"{tr.outcome} after {steps} decisions, score {score}",
             f"  true mu  {_mu_text(tr.mu)}"]
    if tr.files:
        lines.append(f"  files    {', '.join(p.name for p in tr.files)}")
    runs = tr.chosen_runs()
    if runs:
        timeline = " -> ".join(f"{name} d{a}" + (f"-d{b}" if b != a else "")
                               for name, a, b in runs)
        src = ", ".join(f"{k} {n}" for k, n in sorted(tr.sources().items()))
        switches = f"{tr.switches} switch{'' if tr.switches == 1 else 'es'}"
        lines.append(f"  chosen   {timeline}  ({switches}; sources: {src})")
    else:
        lines.append("  chosen   (no planner decisions recorded)")
    missing = steps - len(tr.decisions) if tr.end else 0
    if missing > 0:
        lines.append(f"  note     {missing} of {steps} decisions have no /planner/decision "
                     "message in these files")
    if decisions and tr.decisions:
        names = sorted({n for d in tr.decisions for n in d.collision_rate})
        scenes = {s.decision: s for s in tr.scenes}
        t0 = tr.start_time_s or 0.0
        lines.append(f"  {'dec':>4} {'t[s]':>6} {'ego v':>6} {'accel':>6}  {'chosen':<10}"
                     f"{'collision rate ' + '/'.join(names):<28} p(aggressive) per target")
        for d in tr.decisions:
            sc = scenes.get(d.decision)
            v = f"{sc.ego_v_mps:6.2f}" if sc else "     ?"
            t = d.t_s if d.t_s == d.t_s else (sc.t_s if sc else float("nan"))
            acc = f"{d.accel_mps2:+6.1f}" if d.accel_mps2 is not None else "     ?"
            rates = " ".join(f"{d.collision_rate.get(n, float('nan')):.3f}" for n in names)
            lines.append(f"  {'d' + str(d.decision):>4} {t - t0:6.2f} {v} {acc}  "
                         f"{d.chosen:<10}{rates:<28} {_belief_text(d.belief)}")
    return lines


def episodes_or_error(paths: Sequence[Path], allow_truncated: bool = False,
                      ) -> list[EpisodeTrace]:
    eps = load_episodes(paths, allow_truncated=allow_truncated)
    if not eps:
        where = paths[0] if len(paths) == 1 else f"{len(paths)} files"
        raise BagError(f"{where}: no episodes (no {EPISODE_TOPIC}, {SCENE_TOPIC} or "
                       f"{DECISION_TOPIC} messages)")
    return eps
