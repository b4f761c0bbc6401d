"""stack_summary [--episodes N] [--policies a,b] [--record] [--start] [--managed a,b]
    [--no-activate] [--ros-args ...]

The observer launch/contingency.launch.py starts beside the stack (also `ros2 run contingency_ros
stack_summary`): a StackMonitor (``contingency_ros/ros/monitor.py``) on the stack's domain that
prints one line per episode and, at the end, the summary, with the functions and in the format of
``contingency-stack``. With ``--managed a,b`` it first configures and activates those managed
nodes in that order (the launch file names the sim, the policies and the planner, started with
``activate_on_start: false``), as ``contingency-stack`` does; with ``--no-activate`` it leaves
them unconfigured and prints the ``ros2 lifecycle set`` commands. With ``--start`` it then waits
until the graph is up as ``contingency-stack`` does (every listed policy usable by the planner,
the sim and the planner connected, with ``--record`` the recorder subscribed), then starts the
episodes through /sim/start (the launch file runs the sim with ``autostart: false``). It exits 0
after the N-th episode (``--episodes N``, 0 = never) or on SIGINT/SIGTERM, printing the summary
either way; 1 if a managed node did not come up, the graph did not come up or the sim refused to
start, or, after the summary, if a node reported an unexpected exception in a callback (as
``contingency-stack``). `ros2 run` finds it in lib/contingency_ros/ (scripts/ros2_executable)."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from types import FrameType

STARTUP_TIMEOUT_S = 120.0   # for the graph to come up (contingency-stack's --startup-timeout)
FINISH_GRACE_S = 1.5        # after SIGINT: how long ended episodes wait for their last decisions
SETTLE_S = 0.25             # the graph up for this long before the start


class _Stop:
    requested = False

    @classmethod
    def handler(cls, signum: int, frame: FrameType | None) -> None:
        cls.requested = True


def main(argv: list[str] | None = None) -> int:
    from contingency_ros.ros.runtime_env import prepare_environment

    prepare_environment()
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    from contingency_ros.cli.stack import (
        DECISION_GRACE_S,
        _format_episode,
        _print_summary,
        lifecycle_commands,
        summarise,
    )
    from contingency_ros.ros import topics
    from contingency_ros.ros.lifecycle_manager import LifecycleError, LifecycleManager
    from contingency_ros.ros.monitor import StackMonitor

    ap = argparse.ArgumentParser(prog="stack_summary", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=0,
                    help="exit after this many episodes (default 0: on SIGINT only)")
    ap.add_argument("--policies", default="",
                    help="with --start: comma-separated policy names the planner must have "
                         "usable first")
    ap.add_argument("--record", action="store_true",
                    help="with --start: wait for the recorder's subscription too")
    ap.add_argument("--start", action="store_true",
                    help="start the episodes (/sim/start) once the graph is up")
    ap.add_argument("--managed", default="",
                    help="comma-separated managed node names to configure and activate first, "
                         "in that order (the launch file's sim_node, policies, planner_node)")
    ap.add_argument("--activate", action=argparse.BooleanOptionalAction, default=True,
                    help="bring the --managed nodes up (default); --no-activate: leave them "
                         "unconfigured and print the ros2 lifecycle set commands")
    ap.add_argument("--startup-timeout", type=float, default=STARTUP_TIMEOUT_S)
    argv = sys.argv if argv is None else argv
    args = ap.parse_args(remove_ros_args(argv)[1:])
    policies = [p for p in args.policies.split(",") if p]
    managed = [n for n in args.managed.split(",") if n]

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _Stop.handler)
    context = rclpy.Context()
    rclpy.init(args=argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
    m = StackMonitor(context, name="stack_summary")
    t0 = time.monotonic()
    printed: set[int] = set()

    def print_ready(grace_s: float) -> None:
        for rec in m.take_ready(printed, grace_s):
            print(_format_episode(rec), flush=True)

    def recorder_listens() -> bool:
        """The recorder subscribes to every per-decision topic that has a publisher."""
        wanted = [topics.CLOCK, topics.SCENE, topics.OBSERVATION, topics.EGO_ODOM,
                  topics.EPISODE, topics.GROUND_TRUTH, topics.COMMAND, topics.DECISION,
                  *(topics.policy_topic(p, "action") for p in policies)]
        return all(any(i.node_name == "recorder_node"
                       for i in m.get_subscriptions_info_by_topic(t))
                   for t in wanted if m.count_publishers(t) > 0)

    def connected() -> bool:
        return (set(policies) <= set(m.usable_policies())
                and m.count_subscribers(topics.COMMAND) >= 1
                and m.count_publishers(topics.COMMAND) >= 1
                and m.count_subscribers(topics.OBSERVATION) >= len(policies) + 1
                and m.count_publishers(topics.EPISODE) >= 1
                and m.count_publishers(topics.DECISION) >= 1
                and m.start_client.service_is_ready()
                and (not args.record or recorder_listens()))

    up_since: list[float] = []

    def graph_up() -> bool:
        """connected() for SETTLE_S on end: the publishers match the new subscriptions on
        their own discovery, a few milliseconds after this node sees them."""
        if _Stop.requested:
            return True
        if not connected():
            up_since.clear()
            return False
        if not up_since:
            up_since.append(time.monotonic())
        return time.monotonic() - up_since[0] >= SETTLE_S

    def done() -> bool:
        print_ready(DECISION_GRACE_S)
        return _Stop.requested or (args.episodes > 0 and len(printed) >= args.episodes)

    manager: LifecycleManager | None = None
    try:
        if managed and not args.activate:
            print("stack_summary: activate:=false: the managed nodes wait unconfigured; bring "
                  "them up with:\n  " + "\n  ".join(lifecycle_commands(managed)), flush=True)
        elif managed:
            manager = LifecycleManager(context, "stack_summary_lifecycle")
            try:
                manager.bring_up(managed, args.startup_timeout)
            except LifecycleError as exc:
                print(f"stack_summary: {exc}", file=sys.stderr, flush=True)
                return 1
        if args.start:
            if not m.spin_until(graph_up, args.startup_timeout):
                print(f"stack_summary: the graph was not up within {args.startup_timeout:g} s: "
                      f"planner's usable policies {m.usable_policies()} (expected {policies}), "
                      f"{topics.COMMAND} subscribers {m.count_subscribers(topics.COMMAND)}, "
                      f"{topics.SCENE} subscribers {m.count_subscribers(topics.SCENE)}",
                      file=sys.stderr, flush=True)
                return 1
            if not _Stop.requested:
                ok, text = m.call_start()
                if not ok:
                    print(f"stack_summary: the sim did not start: {text}", file=sys.stderr,
                          flush=True)
                    return 1
                print(f"graph up; policies {', '.join(policies)}; running "
                      f"{args.episodes or 'unlimited'} episodes", flush=True)
        t0 = time.monotonic()
        while not m.spin_until(done, 1.0):
            if not rclpy.ok(context=context):
                break
        if _Stop.requested:
            # Stopped (launch shutting down, Ctrl-C): the decisions of an episode that has
            # just ended may still be on their way.
            m.spin_until(lambda: all(r.complete for r in m.episodes.values()
                                     if r.end is not None), FINISH_GRACE_S)
            print_ready(0.0)
        wall = time.monotonic() - t0
        summary = summarise([m.episodes[k] for k in sorted(printed)], wall,
                            m.exception_counts())
        _print_summary(summary)
        sys.stdout.flush()
        if summary["callback_exceptions"]:
            # As contingency-stack: a bug in a node is a failed run, even if every episode
            # ended (launch then exits 1 too).
            print(f"stack_summary: unexpected exceptions in node callbacks:\n"
                  f"{m.exception_report()}", file=sys.stderr, flush=True)
            return 1
    finally:
        if manager is not None:
            manager.close()
        m.close()
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == "__main__":
    sys.exit(main())
