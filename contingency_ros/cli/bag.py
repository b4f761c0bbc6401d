"""contingency-bag: inspect, print, summarise, plot, recover and replay the recorded episodes
(rosbag2-compatible MCAP files, one per episode, as recorder_node writes them under bags/).

  info PATH...                 like `ros2 bag info`: size, duration, start/end, messages per topic
  echo PATH --topic T          the messages of one topic as YAML-ish text
  summary PATH                 per episode: seed, true mu, outcome, score, steps, and the
                               decision-by-decision timeline of chosen policy and belief
  plot PATH -o out.png         speeds, approach, belief and the planner's choice over time
  recover BROKEN OUT           rewrite an unfinished or damaged file into a valid one
  replay PATH [--rate X]       republish the messages (with /clock), like `ros2 bag play`

PATH is an .mcap file or a folder of them. A missing, empty, non-MCAP or unfinished file, or
one with a damaged chunk (it does not decompress or fails its CRC), gives a one-line error
naming the file (and the chunk's byte offset) and exit status 1 (`info` checks every chunk's
CRC, and says what is wrong with an unfinished or damaged file and how many messages `recover`
would get back); a bad command line exits 2.
With --allow-truncated, echo, summary and plot read what is readable, skip damaged chunks and
say on stderr what they left out.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import signal
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from mcap.exceptions import McapError

from ..bag.errors import BagError, DamagedBagError, TruncatedBagError
from ..bag.reader import (
    FileInfo,
    ReadReport,
    bag_files,
    check_chunks,
    damage_text,
    inspect,
    iter_messages,
    require_complete,
)

if TYPE_CHECKING:
    from ..bag.episode import EpisodeTrace

PROG = "contingency-bag"


def _hint_allow_truncated(exc: BagError) -> BagError:
    """``exc`` with what --allow-truncated would do, where it would read something."""
    if isinstance(exc, DamagedBagError):
        return BagError(f"{exc}; --allow-truncated skips the damaged chunk(s) and reads the rest")
    if isinstance(exc, TruncatedBagError) and exc.readable_messages:
        return BagError(f"{exc}, or --allow-truncated reads them here")
    if isinstance(exc, TruncatedBagError) and exc.cut_in_chunk:
        return BagError(f"{exc}: --allow-truncated decodes what it can of the chunk it is cut "
                        "in")
    return exc


def _warn(reports: Iterable[ReadReport]) -> None:
    for report in reports:
        for line in report.warnings():
            print(f"{PROG}: warning: {line}", file=sys.stderr)


def _files(paths: Sequence[str]) -> list[Path]:
    out: list[Path] = []
    for p in paths:
        out += bag_files(p)
    return out


# ---------------------------------------------------------------------------- subcommands
def require_intact(info: FileInfo) -> None:
    """``DamagedBagError`` (one line: where, how long, how many messages, why, and what
    ``recover`` keeps) when a chunk of the file does not decompress or fails its CRC; the
    summary at the end of the file can be whole all the same."""
    report = check_chunks(info.path)
    if report.damaged:
        intact = max(0, info.chunk_count - len(report.damaged))
        raise DamagedBagError(f"{info.path}: {damage_text(report.damaged)}; `{PROG} recover "
                              f"{info.path} OUT.mcap` keeps the {intact} intact chunk(s) "
                              f"({report.messages} messages)", report.damaged[0].offset)


def cmd_info(args: argparse.Namespace) -> int:
    from ..bag.info import format_info, format_total

    code = 0
    infos: list[FileInfo] = []
    for path in _files(args.path):
        try:
            info = inspect(path)
            require_complete(info)
            require_intact(info)
        except BagError as exc:
            print(f"{PROG}: {exc}", file=sys.stderr)
            code = 1
            continue
        if infos:
            print()
        print("\n".join(format_info(info)))
        infos.append(info)
    if len(infos) > 1:
        print()
        print("\n".join(format_total(infos)))
    return code


def cmd_echo(args: argparse.Namespace) -> int:
    from ..bag.decode import Decoders
    from ..bag.echo import format_value, message_header

    shown = 0
    for path in _files(args.path):
        decoders = Decoders()
        t0 = inspect(path).start_ns
        report = ReadReport(path)
        try:
            for raw in iter_messages(path, [args.topic], allow_truncated=args.allow_truncated,
                                     report=report):
                if args.limit and shown >= args.limit:
                    return 0
                msg = decoders.decode(raw)
                print(message_header(raw.topic, raw.channel.type, raw.log_time_ns, t0))
                print("\n".join(format_value(msg, max_items=args.max_items)))
                print("---")
                shown += 1
        except (DamagedBagError, TruncatedBagError) as exc:
            sys.stdout.flush()
            raise _hint_allow_truncated(exc) from None
        sys.stdout.flush()
        _warn([report])
    return 0


def _select(args: argparse.Namespace) -> list[EpisodeTrace]:
    from ..bag.episode import episodes_or_error

    files = _files(args.path)
    reports: list[ReadReport] = []
    try:
        for f in files:
            if not args.allow_truncated:
                require_complete(inspect(f))
        eps = episodes_or_error(files, allow_truncated=args.allow_truncated, reports=reports)
    except (DamagedBagError, TruncatedBagError) as exc:
        raise _hint_allow_truncated(exc) from None
    _warn(reports)
    if args.episode is not None:
        eps = [e for e in eps if e.episode == args.episode]
        if not eps:
            raise BagError(f"no episode {args.episode} in {', '.join(map(str, args.path))}")
    return eps


def cmd_summary(args: argparse.Namespace) -> int:
    from ..bag.episode import format_summary

    eps = _select(args)
    for i, tr in enumerate(eps):
        if i:
            print()
        print("\n".join(format_summary(tr, decisions=not args.brief)))
    if args.json:
        def finite(values: Iterable[float] | None) -> list[float | None] | None:
            return None if values is None else [v if math.isfinite(v) else None for v in values]

        Path(args.json).write_text(json.dumps([{
            "episode": tr.episode, "seed": tr.seed, "mu": tr.mu, "outcome": tr.outcome,
            "score": tr.score, "steps": tr.steps, "files": [str(p) for p in tr.files],
            "target_ids": list(tr.target_ids),
            "desired_speed_mps": finite(tr.desired_speed_mps),
            "chosen": [d.chosen for d in tr.decisions],
            "chosen_runs": [list(r) for r in tr.chosen_runs()],
            "belief": [finite(d.belief) for d in tr.decisions],   # by target id; null: untracked
        } for tr in eps], indent=1) + "\n")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from ..bag.plot import plot_episode

    if importlib.util.find_spec("matplotlib") is None:
        raise BagError("plot needs matplotlib, which the runtime install leaves out: pip "
                       "install 'contingency_ros[plot]' (or matplotlib)")
    eps = _select(args)
    out = Path(args.output)
    if len(eps) == 1:
        print(f"wrote {plot_episode(eps[0], out)}")
        return 0
    for tr in eps:
        path = out.with_name(f"{out.stem}_e{tr.episode:04d}{out.suffix or '.png'}")
        print(f"wrote {plot_episode(tr, path)}")
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    from ..bag.recover import recover

    report = recover(args.broken, args.out, overwrite=args.force)
    print(report.line())
    for topic, n in report.topics.items():
        print(f"  {topic}: {n}")
    return 0


_stop_requested = False


def _request_stop(signum: int, frame: FrameType | None) -> None:
    global _stop_requested
    _stop_requested = True


def cmd_replay(args: argparse.Namespace) -> int:
    from ..bag.replay import replay

    files = _files(args.path)
    for f in files:
        require_complete(inspect(f))
    previous = signal.signal(signal.SIGINT, _request_stop)
    try:
        report = replay(files, rate=args.rate, topics=args.topics, clock=args.clock,
                        clock_hz=args.clock_hz, delay_s=args.delay,
                        wait_subscribers_s=args.wait_subscribers,
                        stop=lambda: _stop_requested,
                        progress=None if args.quiet else lambda s: print(s, flush=True))
    finally:
        signal.signal(signal.SIGINT, previous)
    state = "interrupted after" if _stop_requested else "replayed"
    print(f"{state} {report.messages} messages on {len(report.topics)} topics "
          f"(+{report.clock_messages} generated /clock) in {report.wall_s:.2f} s wall for "
          f"{report.bag_span_s:.2f} s of bag time (rate {args.rate:g})")
    return 130 if _stop_requested else 0


# --------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="what a bag holds, like ros2 bag info")
    p.add_argument("path", nargs="+", help=".mcap file(s) or folder(s)")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("echo", help="messages of one topic as YAML-ish text")
    p.add_argument("path", nargs="+", help=".mcap file(s) or folder(s)")
    p.add_argument("--topic", "-t", required=True, help="topic to print, e.g. /sim/scene")
    p.add_argument("--limit", "-n", type=int, default=0, help="at most N messages (0 = all)")
    p.add_argument("--max-items", type=int, default=64,
                   help="array elements shown per field (default 64)")
    p.add_argument("--allow-truncated", action="store_true",
                   help="read what is readable of an unfinished file instead of refusing it")
    p.set_defaults(func=cmd_echo)

    for name, helptext, func in (
            ("summary", "per episode: seed, mu, outcome, score, steps, policy/belief timeline",
             cmd_summary),
            ("plot", "draw an episode: speeds, approach, belief, chosen policy, the end",
             cmd_plot)):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("path", nargs="+", help=".mcap file(s) or folder(s)")
        p.add_argument("--episode", "-e", type=int, default=None,
                       help="only this episode index (default: every episode found)")
        p.add_argument("--allow-truncated", action="store_true",
                       help="read what is readable of unfinished files instead of refusing them")
        if name == "summary":
            p.add_argument("--brief", action="store_true", help="no per-decision rows")
            p.add_argument("--json", default=None, help="also write the summary as JSON here")
        else:
            p.add_argument("-o", "--output", required=True,
                           help="image file (PNG/SVG/PDF); with several episodes, one file "
                                "each, named <stem>_e<k>.<suffix>")
        p.set_defaults(func=func)

    p = sub.add_parser("recover", help="rewrite an unfinished or damaged file into a valid one")
    p.add_argument("broken", help="the unfinished or damaged .mcap")
    p.add_argument("out", help="output .mcap (or a folder for <name>.recovered.mcap)")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    p.set_defaults(func=cmd_recover)

    p = sub.add_parser("replay", help="republish the messages with /clock, like ros2 bag play")
    p.add_argument("path", nargs="+", help=".mcap file(s) or folder(s), merged by log time")
    p.add_argument("--rate", "-r", type=float, default=1.0,
                   help="speed factor over the recorded pace (default 1; 10 = ten times faster)")
    p.add_argument("--topics", nargs="+", default=None, help="only these topics")
    p.add_argument("--clock", choices=("auto", "recorded", "bag", "none"), default="auto",
                   help="/clock: the recorded one (sim time; default when the bag has it), "
                        "'bag' = generated from log times like ros2 bag play --clock, or none")
    p.add_argument("--clock-hz", type=float, default=40.0,
                   help="rate of a generated /clock in wall Hz (default 40)")
    p.add_argument("--delay", type=float, default=0.5,
                   help="wall seconds between creating the publishers and the first message, "
                        "for subscribers to connect (default 0.5)")
    p.add_argument("--wait-subscribers", type=float, default=0.0, metavar="S",
                   help="first wait up to S wall seconds for every topic to have a subscriber "
                        "(default 0: don't wait)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_replay)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "rate", 1.0) <= 0:
        build_parser().error(f"--rate must be > 0, got {args.rate}")
    try:
        return int(args.func(args))
    except BagError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    except (McapError, OSError) as exc:
        if isinstance(exc, BrokenPipeError):       # `... | head`: stop quietly
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        print(f"{PROG}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
