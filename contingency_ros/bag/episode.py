"""Episodes as the bag tells them: the sim's start and end events (seed, outcome, score,
steps), the hidden truth (behaviours μ and desired speeds, from ``/sim/ground_truth``), the
scene at every decision (ego and perceived targets' speeds and positions) and the planner's
decisions (chosen policy, source, belief p(aggressive) per target, estimated collision rate
per policy). ``summary`` prints it; ``plot`` draws it.

Targets are identified by their track id (``PerceivedTarget.id``, ``TargetTruth.id``, the
planner's ``"target_ids"``): every per-target tuple of an episode is in the order of
``EpisodeTrace.target_ids`` (the sorted ids; the stack's ids are 0..N-1, so position = id),
NaN where a target was not perceived or not tracked at that decision. The events and decisions
are contingency_msgs/EpisodeEvent and PlannerDecision; older bags (events and decisions as JSON
in ``std_msgs/String``, scenes as ``sensor_msgs/JointState`` with the label in
``header.frame_id``, μ in the start event, a belief without ``"target_ids"``) read too, targets
by position.

Topic names and message layouts are the stack's (docs/runtime.md); they are repeated here
because this library never imports the ROS glue (a test checks they agree).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .decode import Decoders
from .errors import BagError
from .labels import parse_label
from .reader import ReadReport, inspect, iter_messages

EPISODE_TOPIC = "/sim/episode"
SCENE_TOPIC = "/sim/scene"
GROUND_TRUTH_TOPIC = "/sim/ground_truth"
DECISION_TOPIC = "/planner/decision"
COMMAND_TOPIC = "/planner/command"
EPISODE_TOPICS = (EPISODE_TOPIC, SCENE_TOPIC, GROUND_TRUTH_TOPIC, DECISION_TOPIC, COMMAND_TOPIC)
NAN = float("nan")


@dataclass(frozen=True)
class SceneSample:
    decision: int
    t_s: float                      # sim time of the scene (header.stamp)
    ego_s_m: float                  # arc length along the ego's path
    ego_v_mps: float
    target_d_m: tuple[float, ...]   # distance before the conflict point, per target id
    target_v_mps: tuple[float, ...]  # speed, per target id (NaN: not perceived)


@dataclass(frozen=True)
class DecisionRecord:
    decision: int
    t_s: float
    chosen: str
    source: str
    belief: tuple[float, ...]           # p(aggressive) per target id (NaN: not tracked)
    collision_rate: dict[str, float]    # per policy name
    compute_ms: float | None
    accel_mps2: float | None


@dataclass(frozen=True)
class GroundTruthSample:
    """The episode's hidden truth (``/sim/ground_truth``) at its first recorded decision."""

    decision: int
    seed: int
    behaviour: Mapping[int, int]            # by target id: 0 cooperative, 1 aggressive
    desired_speed_mps: Mapping[int, float]  # by target id


@dataclass
class EpisodeTrace:
    episode: int
    start: dict[str, Any] | None = None
    end: dict[str, Any] | None = None
    scenes: list[SceneSample] = field(default_factory=list)
    decisions: list[DecisionRecord] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    truth: GroundTruthSample | None = None
    target_ids: tuple[int, ...] = ()        # the order of every per-target tuple

    @property
    def seed(self) -> int | None:
        for ev in (self.start, self.end):
            if ev and isinstance(ev.get("seed"), int):
                return int(ev["seed"])
        return self.truth.seed if self.truth is not None else None

    @property
    def mu(self) -> list[int] | None:
        """The true behaviour of each target (1 aggressive), in ``target_ids`` order: from the
        ground truth, else (older bags) the start event's ``"mu"``."""
        if self.truth is not None:
            if all(i in self.truth.behaviour for i in self.target_ids):
                return [int(self.truth.behaviour[i]) for i in self.target_ids]
            return None
        mu = (self.start or {}).get("mu")
        return [int(x) for x in mu] if isinstance(mu, list) else None

    @property
    def desired_speed_mps(self) -> tuple[float, ...] | None:
        """Each target's true desired speed, in ``target_ids`` order (from the ground truth)."""
        if self.truth is None:
            return None
        return tuple(float(self.truth.desired_speed_mps.get(i, NAN)) for i in self.target_ids)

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


def _stamp_s(msg: Any) -> float:
    return float(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)


def _event(msg: Any) -> dict[str, Any] | None:
    """A /sim/episode message (contingency_msgs/EpisodeEvent, or JSON in a String) as the dict
    of its fields: ``event``, ``episode``, ``seed``, ``sim_time_s``, and ``mode`` (start) or
    ``outcome``, ``steps``, ``score``, ``late_commands``, ``fallback_decisions`` (end)."""
    if hasattr(msg, "data"):
        return _json(msg)
    try:
        ev: dict[str, Any] = {"event": str(msg.event), "episode": int(msg.episode),
                              "seed": int(msg.seed), "sim_time_s": float(msg.sim_time_s)}
        if ev["event"] == "start":
            ev["mode"] = str(msg.mode)
        else:
            ev.update(outcome=str(msg.outcome), steps=int(msg.steps), score=float(msg.score),
                      late_commands=int(msg.late_commands),
                      fallback_decisions=int(msg.fallback_decisions))
    except (AttributeError, TypeError, ValueError):
        return None
    return ev


def _decision_fields(msg: Any) -> dict[str, Any] | None:
    """The fields ``_decision`` reads of a /planner/decision message (contingency_msgs/
    PlannerDecision, or JSON in a String), under the JSON's names."""
    if hasattr(msg, "data"):
        return _json(msg)
    try:
        return {"label": f"e{int(msg.episode)}/d{int(msg.decision)}", "stamp_s": _stamp_s(msg),
                "chosen": str(msg.chosen), "source": str(msg.source),
                "policies": [{"name": str(p.name), "collision_rate": float(p.collision_rate)}
                             for p in msg.policies],
                "compute_time_ms": float(msg.compute_time_ms),
                "accel_mps2": float(msg.accel_mps2),
                "belief": [float(t.p_aggressive) for t in msg.targets],
                "target_ids": [int(t.id) for t in msg.targets]}
    except (AttributeError, TypeError, ValueError):
        return None


@dataclass
class _Raw:
    """An episode's per-target data before its target ids are all known: by id."""

    scenes: list[tuple[SceneSample, dict[int, tuple[float, float]]]] = field(
        default_factory=list)
    decisions: list[tuple[DecisionRecord, dict[int, float]]] = field(default_factory=list)
    truths: list[GroundTruthSample] = field(default_factory=list)


def _scene(msg: Any) -> tuple[int, SceneSample, dict[int, tuple[float, float]]] | None:
    """(episode, sample without targets, {id: (distance, speed)}) of a /sim/scene message:
    contingency_msgs/PerceivedScene, or sensor_msgs/JointState as older bags have it."""
    if hasattr(msg, "position"):            # JointState: ego, then targets, by position
        label = parse_label(msg.header.frame_id)
        pos, vel = _floats(msg.position), _floats(msg.velocity)
        if label is None or label[1] is None or not pos or len(pos) != len(vel):
            return None
        return label[0], SceneSample(label[1], _stamp_s(msg), pos[0], vel[0], (), ()), {
            i: (d, v) for i, (d, v) in enumerate(zip(pos[1:], vel[1:], strict=True))}
    try:
        targets = {int(t.id): (float(t.distance_m), float(t.speed_mps)) for t in msg.targets}
        return int(msg.episode), SceneSample(
            int(msg.decision), _stamp_s(msg), float(msg.ego_progress_m),
            float(msg.ego_speed_mps), (), ()), targets
    except (AttributeError, TypeError, ValueError):
        return None


def _truth(msg: Any) -> tuple[int, GroundTruthSample] | None:
    try:
        return int(msg.episode), GroundTruthSample(
            decision=int(msg.decision), seed=int(msg.seed),
            behaviour={int(t.id): int(t.behaviour) for t in msg.targets},
            desired_speed_mps={int(t.id): float(t.desired_speed_mps) for t in msg.targets})
    except (AttributeError, TypeError, ValueError):
        return None


def _decision(d: dict[str, Any]) -> tuple[int, DecisionRecord, dict[int, float]] | None:
    label = parse_label(str(d.get("label", "")))
    if label is None or label[1] is None:
        return None
    rates = {str(p.get("name")): float(p.get("collision_rate", NAN))
             for p in d.get("policies", []) if isinstance(p, dict)}
    compute = d.get("compute_time_ms", d.get("compute_ms"))
    accel = d.get("accel_mps2")
    belief = _floats(d.get("belief", []))
    ids = d.get("target_ids")
    if not (isinstance(ids, list) and len(ids) == len(belief)
            and all(isinstance(i, int) and not isinstance(i, bool) for i in ids)):
        ids = list(range(len(belief)))      # older bags: the belief is per target, in order
    return label[0], DecisionRecord(
        decision=label[1], t_s=float(d.get("stamp_s", NAN)),
        chosen=str(d.get("chosen", "?")), source=str(d.get("source", "?")), belief=(),
        collision_rate=rates,
        compute_ms=float(compute) if isinstance(compute, (int, float)) else None,
        accel_mps2=float(accel) if isinstance(accel, (int, float)) else None,
    ), dict(zip(ids, belief, strict=True))


def _finish(tr: EpisodeTrace, raw: _Raw) -> None:
    """Target ids, the ground truth of the episode, and every per-target tuple by id."""
    if raw.truths:
        tr.truth = min(raw.truths, key=lambda t: t.decision)
    ids = set(tr.truth.behaviour) if tr.truth is not None else set()
    for _, targets in raw.scenes:
        ids.update(targets)
    for _, belief in raw.decisions:
        ids.update(belief)
    tr.target_ids = tuple(sorted(ids))
    scenes = {}
    for sc, targets in raw.scenes:
        scenes[sc.decision] = SceneSample(
            sc.decision, sc.t_s, sc.ego_s_m, sc.ego_v_mps,
            target_d_m=tuple(targets.get(i, (NAN, NAN))[0] for i in tr.target_ids),
            target_v_mps=tuple(targets.get(i, (NAN, NAN))[1] for i in tr.target_ids))
    tr.scenes = [scenes[k] for k in sorted(scenes)]
    decisions = {}
    for rec, belief in raw.decisions:
        decisions[rec.decision] = DecisionRecord(
            rec.decision, rec.t_s, rec.chosen, rec.source,
            tuple(belief.get(i, NAN) for i in tr.target_ids), rec.collision_rate,
            rec.compute_ms, rec.accel_mps2)
    tr.decisions = [decisions[k] for k in sorted(decisions)]


def load_episodes(paths: Sequence[str | Path], *, allow_truncated: bool = False,
                  reports: list[ReadReport] | None = None) -> list[EpisodeTrace]:
    """Every episode found in the files, merged across files, by episode index.

    A ground truth goes to the episode its ``episode`` field names, and only to an episode
    with other messages in the files: the latched ``/sim/ground_truth`` a file may hold from
    the episode before it (a recorder's repeat, or a late joiner's history) neither makes an
    episode of its own nor stands for the next one's truth. With ``reports``, what reading
    each file left out (``allow_truncated``) is appended to it, a ``ReadReport`` per file."""
    episodes: dict[int, EpisodeTrace] = {}
    raws: dict[int, _Raw] = {}
    truths: dict[int, list[GroundTruthSample]] = {}

    def trace(k: int, path: Path) -> tuple[EpisodeTrace, _Raw]:
        tr = episodes.setdefault(k, EpisodeTrace(k))
        if path not in tr.files:
            tr.files.append(path)
        return tr, raws.setdefault(k, _Raw())

    for path in map(Path, paths):
        info = inspect(path)
        present = [t for t in EPISODE_TOPICS if t in {c.topic for c in info.channels.values()}]
        if not present:
            continue
        decoders = Decoders()
        report = ReadReport(path)
        if reports is not None:
            reports.append(report)
        for raw in iter_messages(path, present, allow_truncated=allow_truncated, report=report):
            msg = decoders.decode(raw)
            if raw.topic == EPISODE_TOPIC:
                ev = _event(msg)
                if ev is None or not isinstance(ev.get("episode"), int):
                    continue
                tr, _ = trace(int(ev["episode"]), path)
                if ev.get("event") == "start":
                    tr.start = ev
                elif ev.get("event") == "end":
                    tr.end = ev
            elif raw.topic == SCENE_TOPIC:
                sc = _scene(msg)
                if sc is not None:
                    trace(sc[0], path)[1].scenes.append((sc[1], sc[2]))
            elif raw.topic == GROUND_TRUTH_TOPIC:
                gt = _truth(msg)
                if gt is not None:
                    truths.setdefault(gt[0], []).append(gt[1])
            elif raw.topic == DECISION_TOPIC:
                d = _decision_fields(msg)
                rec = _decision(d) if d is not None else None
                if rec is not None:
                    trace(rec[0], path)[1].decisions.append((rec[1], rec[2]))
    for k, tr in episodes.items():
        raws[k].truths = truths.get(k, [])
        _finish(tr, raws[k])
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
    v0 = tr.desired_speed_mps
    if v0:
        lines.append(f"  desired  {' '.join(f'{v:.1f}' for v in v0)} m/s (per target)")
    if tr.target_ids and tr.target_ids != tuple(range(len(tr.target_ids))):
        lines.append(f"  targets  ids {' '.join(map(str, tr.target_ids))}")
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
                      reports: list[ReadReport] | None = None) -> list[EpisodeTrace]:
    eps = load_episodes(paths, allow_truncated=allow_truncated, reports=reports)
    if not eps:
        where = paths[0] if len(paths) == 1 else f"{len(paths)} files"
        raise BagError(f"{where}: no episodes (no {EPISODE_TOPIC}, {SCENE_TOPIC} or "
                       f"{DECISION_TOPIC} messages)")
    return eps
