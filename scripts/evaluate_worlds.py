"""Evaluates every training run of models/runs in each world-only condition
(``contingency_ros.world_conditions``) and in the SUMO world, on Table 1's episodes, and writes
docs/results/<group>/<name>.json (and the CLI's Markdown beside it) for
scripts/render_results.py. Groups: ``worlds`` (the world-only conditions and SUMO, default) and
``sensing`` (sensing ranges and the occluded corner).

    .venv/bin/python scripts/evaluate_worlds.py                  # every condition (~20 min)
    .venv/bin/python scripts/evaluate_worlds.py --only slower sumo
    .venv/bin/python scripts/evaluate_worlds.py --controllers time_margin \
        --out docs/results/worlds_time_margin     # the baseline, added to the tables
    .venv/bin/python scripts/evaluate_worlds.py --group sensing  # -> docs/results/sensing
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
from pathlib import Path

from contingency_ros.cli import eval as eval_cli
from contingency_ros.world_conditions import GROUPS, by_name

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--group", choices=sorted(GROUPS), default="worlds",
                    help="which conditions (default worlds: "
                         f"{', '.join(c.name for c in GROUPS['worlds'])}; sensing: "
                         f"{', '.join(c.name for c in GROUPS['sensing'])})")
    ap.add_argument("--only", nargs="+", metavar="NAME",
                    help="conditions to evaluate (default: every one of the group)")
    ap.add_argument("--runs", type=Path, default=Path("models/runs"),
                    help="runs directory (default models/runs; run from the repository root)")
    ap.add_argument("--out", type=Path, default=None,
                    help="output directory (default docs/results/<group>)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--configs", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--controllers", nargs="+", metavar="NAME",
                    help="controllers to evaluate (default: contingency-eval's), e.g. "
                    "time_margin --out docs/results/worlds_time_margin: the baseline on the "
                    "same episodes, which scripts/render_results.py adds to the world tables")
    args = ap.parse_args(argv)
    try:
        conditions = ([by_name(n) for n in args.only] if args.only
                      else list(GROUPS[args.group]))
    except ValueError as exc:
        ap.error(str(exc))
    if args.out is None:
        args.out = Path("docs/results") / args.group
    args.out.mkdir(parents=True, exist_ok=True)
    for i, c in enumerate(conditions, 1):
        print(f"[{i}/{len(conditions)}] {c.name}: {c.label}", file=sys.stderr, flush=True)
        cli = ["--runs", str(args.runs), "--seeds", *map(str, args.seeds),
               "--configs", str(args.configs), "--jobs", str(args.jobs),
               "--world", c.world, "--json", str(args.out / f"{c.name}.json")]
        if args.controllers:
            cli += ["--controllers", *args.controllers]
        for o in c.world_overrides:
            cli += ["--world-set", o]
        text = io.StringIO()
        with contextlib.redirect_stdout(text):
            code = eval_cli.main(cli)
        (args.out / f"{c.name}.md").write_text(text.getvalue())
        print(text.getvalue().splitlines()[0] if text.getvalue() else "", file=sys.stderr)
        if code != 0:
            return code
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
