"""contingency-demo: H-control driving the ego through sampled left turns, offline (no ROS).

Each episode draws a scenario from the evaluation distribution (every target's behaviour
cooperative or aggressive with probability 1/2, positions from the scenario's spawn
distribution); the planner keeps p(mu | tau), rolls both policies out under M sampled mu at every
decision and hands control to the safer one. Prints success rate and average score.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..episodes import Summary, run_hcontrol, sample_initial_configurations
from ..planner import ContingencyPlanner, Policy
from ..scenario import ScenarioError, load_scenario
from ..simulator import Simulator

DEFAULT_MODELS = Path(__file__).resolve().parents[2] / "models"


def load_policies(sim: Simulator, models: Path | None) -> tuple[list[Policy], str]:
    """pi* and pi1 (with replay-buffer init.) from ``models``; scripted stand-ins if absent."""
    if models is not None and (models / "pi_star.safetensors").exists():
        from ..evaluation import HCONTROL_POLICIES
        from ..evaluation import load_policies as load_checkpoints
        names = HCONTROL_POLICIES["hcontrol_rbinit"]
        loaded = load_checkpoints(sim.scenario, models, names)
        return [loaded[n] for n in names], f"trained policies from {models}"
    from ..scripted import GapAcceptancePolicy
    return ([GapAcceptancePolicy(sim, 0.0), GapAcceptancePolicy(sim, 1.0)],
            "scripted gap-acceptance policies (no trained models found)")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="contingency-demo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100, help="episodes to run (default 100)")
    ap.add_argument("--seed", type=int, default=0, help="seed of scenarios and planner")
    ap.add_argument("--samples", type=int, default=None,
                    help="M, configurations rolled out per policy (default: scenario's)")
    ap.add_argument("--scenario", type=Path, default=None, help="scenario YAML (default: packaged)")
    ap.add_argument("--models", type=Path, default=DEFAULT_MODELS,
                    help=f"directory of trained checkpoints (default {DEFAULT_MODELS})")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    try:
        sim = Simulator(load_scenario(args.scenario))
    except ScenarioError as exc:
        print(f"contingency-demo: {exc}", file=sys.stderr)
        return 2
    policies, source = load_policies(sim, args.models)
    print(f"H-control over {args.episodes} sampled scenarios, seed {args.seed}, {source}")
    initial = sample_initial_configurations(sim, args.episodes, args.seed)
    with tqdm(total=args.episodes, desc="episodes", disable=not sys.stderr.isatty()) as bar:
        results = run_hcontrol(sim, policies, initial, args.seed, progress=bar.update,
                               planner=ContingencyPlanner(sim, samples=args.samples))
    s = Summary.of(results)
    switches = np.mean([r.policy_switches for r in results])
    print(f"success rate {s.success_rate:.3f}  average score {s.avg_score:.3f} "
          f"(successful episodes)  collisions {s.collision_rate:.3f}  "
          f"policy switches/episode {switches:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
