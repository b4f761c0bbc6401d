"""Writes docs/foxglove_layout.json, the Foxglove layout of docs/view.md, with foxglove-sdk's
``foxglove.layouts`` (so that the file follows the SDK's layout schema):

    .venv/bin/python scripts/foxglove_layout.py [--check]

Panels: 3D (the markers and the ego's odometry in the ``map`` frame), Plot (belief and
estimated collision rates from /view/belief), Raw Messages (/planner/decision) and Diagnostics
(/diagnostics). ``--check`` exits 1 if the file differs from what this writes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

OUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove_layout.json"
BELIEF = "/view/belief"
# Tracks plotted: the scenario has up to 8 targets, in lane order.
TRACKS = 4


def layout() -> fl.Layout:
    three_d = fl.ThreeDeePanel(title="Intersection", config=fl.ThreeDeeConfig(
        follow_tf="map", fixed_frame="map",
        camera_state=fl.ThreeDeeCameraState(distance=60.0, perspective=False, phi=0.0,
                                            target=(0.0, 0.0, 0.0)),
        layers={"grid": fl.BaseRendererGridLayerSettings()},
        topics={"/sim/markers": fl.BaseRendererRosMarkerTopicSettings(visible=True),
                "/sim/ego_odom": fl.BaseRendererPoseTopicSettings(visible=True, type="arrow")}))
    belief = fl.PlotPanel(title="Belief p(aggressive)", config=fl.PlotConfig(
        min_y_value=0.0, max_y_value=1.0, show_legend=True, x_axis_val="timestamp",
        paths=[fl.PlotSeries(value=f"{BELIEF}.p_aggressive[{i}]", label=f"track {i}",
                             timestamp_method="receiveTime") for i in range(TRACKS)]
        + [fl.PlotSeries(value=f"{BELIEF}.p_aggressive_max", label="max",
                         timestamp_method="receiveTime")]))
    rates = fl.PlotPanel(title="Estimated collision rate", config=fl.PlotConfig(
        min_y_value=0.0, max_y_value=1.0, show_legend=True, x_axis_val="timestamp",
        paths=[fl.PlotSeries(value=f"{BELIEF}.collision_rate.{name}", label=name,
                             timestamp_method="receiveTime") for name in ("pi_star", "pi1_rbinit")]
        + [fl.PlotSeries(value=f"{BELIEF}.chosen_collision_rate", label="chosen",
                         timestamp_method="receiveTime")]))
    decision = fl.RawMessagesPanel(title="Decision", config=fl.RawMessagesConfig(
        topic_path="/planner/decision", expansion="none"))
    diagnostics = fl.DiagnosticsSummaryPanel(title="Diagnostics",
                                             config=fl.DiagnosticsSummaryConfig(
                                                 topic_to_render="/diagnostics",
                                                 sort_by_level=True))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=belief), fl.SplitItem(content=rates)])
    bottom = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(content=decision), fl.SplitItem(content=diagnostics)])
    top = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=2, content=right)])
    return fl.Layout(content=fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=2, content=top), fl.SplitItem(proportion=1, content=bottom)]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    text = json.dumps(json.loads(layout().to_json()), indent=2) + "\n"
    if args.check:
        same = OUT.is_file() and OUT.read_text() == text
        print(f"{OUT}: {'up to date' if same else 'differs: rerun without --check'}")
        return 0 if same else 1
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
