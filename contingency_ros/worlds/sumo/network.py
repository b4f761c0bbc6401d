"""The SUMO network of the left turn, generated from the scenario's geometry with netconvert.

Two roads cross at the origin, one ``lane_width_m`` lane each way (right-hand traffic, the
scenario's coordinates kept: ``--offset.disable-normalization``). The north-south road has the
higher edge priority, so the ego's left turn from the south (``ego_approach`` ->
``ego_exit``, west) is a minor link that yields to the oncoming straight movement from the
north (``oncoming_approach`` -> ``oncoming_exit``). The junction radius is chosen so that
netconvert cuts the approaches exactly where the scenario's arc starts and ends (half-size
``turn_radius - lane_width / 2``), and the left turn's connection is given the scenario's arc
as its shape, so the ego's internal lanes are the arc itself.

The generated files live in a cache folder keyed by a digest of everything they depend on
(the plain XML, netconvert's options, the route file, SUMO's version), rebuilt if a file in it
was altered:
``$CONTINGENCY_SUMO_CACHE``, else ``$XDG_CACHE_HOME/contingency_ros/sumo``, else
``~/.cache/contingency_ros/sumo``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ...scenario import Scenario
from ..base import WorldError
from .backend import netconvert_binary, sumo_home, sumo_version
from .vtypes import SumoDrivers, routes_xml

CACHE_ENV = "CONTINGENCY_SUMO_CACHE"
NET_FILE = "left_turn.net.xml"
ROUTE_FILE = "left_turn.rou.xml"
NET_STAMP = "net.sha256"

JUNCTION = "centre"
EGO_APPROACH, EGO_EXIT = "ego_approach", "ego_exit"              # south -> centre -> west
ONCOMING_APPROACH, ONCOMING_EXIT = "oncoming_approach", "oncoming_exit"  # north -> south
EGO_STRAIGHT, WEST_IN, EAST_IN, EAST_OUT = "north_out", "west_in", "east_in", "east_out"

MAJOR_PRIORITY, MINOR_PRIORITY = 2, 1
ARC_SEGMENTS = 64                # the left turn's shape: chord error R(1 - cos(pi/256)) < 1 mm
EDGE_MARGIN_M = 20.0             # road beyond what an episode can reach
ONCOMING_MARGIN_M = 150.0        # road behind the farthest target a scenario can spawn
LANE_SPEED_FACTOR = 1.5          # lane speed limit over the fastest desired speed: never binds
NETCONVERT_OPTIONS = (
    "--no-turnarounds", "true",
    "--offset.disable-normalization", "true",     # keep the scenario's coordinates
    "--junctions.limit-turn-speed", "-1",         # no curvature speed limit on the turn
    "--precision", "4",                           # 0.1 mm in the net file
)

Point = tuple[float, float]


@dataclass(frozen=True)
class JunctionPlan:
    """Where everything goes, in the scenario's metres (x east, y north, junction at 0, 0)."""

    lane_width_m: float
    turn_radius_m: float
    junction_half_m: float        # the approaches end this far from the centre
    approach_lane_m: float        # ego_approach (and oncoming_exit) lane length
    exit_lane_m: float            # ego_exit and the side roads
    oncoming_lane_m: float        # oncoming_approach (and north_out) lane length
    lane_speed_mps: float

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> JunctionPlan:
        g, t, length = scenario.geometry, scenario.targets, scenario.vehicles.length_m
        w, radius = g.lane_width_m, g.turn_radius_m
        half = radius - w / 2.0
        if half - w < 0.0:
            raise WorldError(f"geometry.turn_radius_m = {radius} is too small for the SUMO "
                             f"world: its junction needs a turn radius of at least 1.5 x "
                             f"lane_width_m = {1.5 * w}")
        farthest_spawn_m = (t.first_distance_max_m + (t.count - 1) * t.time_headway_max_s
                            * t.desired_speed_max_mps)
        fastest = max(t.desired_speed_max_mps, scenario.ego.max_speed_mps)
        return cls(
            lane_width_m=w, turn_radius_m=radius, junction_half_m=half,
            approach_lane_m=math.ceil(g.approach_length_m + length + EDGE_MARGIN_M),
            exit_lane_m=math.ceil(g.exit_length_m + 2.0 * length + EDGE_MARGIN_M),
            oncoming_lane_m=math.ceil(ONCOMING_MARGIN_M + farthest_spawn_m + length),
            lane_speed_mps=round(LANE_SPEED_FACTOR * fastest, 2),
        )

    def arc(self) -> list[Point]:
        """The ego's left turn (centre line), from the end of ego_approach to ego_exit."""
        w, r = self.lane_width_m, self.turn_radius_m
        cx = cy = w / 2.0 - r
        return [(cx + r * math.cos(k * math.pi / 2 / ARC_SEGMENTS),
                 cy + r * math.sin(k * math.pi / 2 / ARC_SEGMENTS))
                for k in range(ARC_SEGMENTS + 1)]

    def nodes_xml(self) -> str:
        h = self.junction_half_m
        root = ET.Element("nodes")
        ET.SubElement(root, "node", {"id": JUNCTION, "x": "0", "y": "0", "type": "priority",
                                     "radius": _num(h - self.lane_width_m)})
        for name, x, y in (("south", 0.0, -(h + self.approach_lane_m)),
                           ("north", 0.0, h + self.oncoming_lane_m),
                           ("west", -(h + self.exit_lane_m), 0.0),
                           ("east", h + self.exit_lane_m, 0.0)):
            ET.SubElement(root, "node", {"id": name, "x": _num(x), "y": _num(y)})
        return _xml(root)

    def edges_xml(self) -> str:
        root = ET.Element("edges")
        for edge, a, b, priority in (
                (EGO_APPROACH, "south", JUNCTION, MAJOR_PRIORITY),
                (ONCOMING_EXIT, JUNCTION, "south", MAJOR_PRIORITY),
                (ONCOMING_APPROACH, "north", JUNCTION, MAJOR_PRIORITY),
                (EGO_STRAIGHT, JUNCTION, "north", MAJOR_PRIORITY),
                (WEST_IN, "west", JUNCTION, MINOR_PRIORITY),
                (EGO_EXIT, JUNCTION, "west", MINOR_PRIORITY),
                (EAST_IN, "east", JUNCTION, MINOR_PRIORITY),
                (EAST_OUT, JUNCTION, "east", MINOR_PRIORITY)):
            ET.SubElement(root, "edge", {
                "id": edge, "from": a, "to": b, "priority": str(priority), "numLanes": "1",
                "width": _num(self.lane_width_m), "speed": _num(self.lane_speed_mps)})
        return _xml(root)

    def connections_xml(self) -> str:
        """The ego's left turn on the scenario's arc; naming one connection of an edge drops
        netconvert's guesses for that edge, so its straight and right turn are listed too."""
        root = ET.Element("connections")
        shape = " ".join(f"{x:.6f},{y:.6f}" for x, y in self.arc())
        for to, extra in ((EGO_EXIT, {"shape": shape}), (EGO_STRAIGHT, {}), (EAST_OUT, {})):
            ET.SubElement(root, "connection", {"from": EGO_APPROACH, "to": to,
                                               "fromLane": "0", "toLane": "0", **extra})
        return _xml(root)


def _num(x: float) -> str:
    return f"{x:.6g}"


def _xml(root: ET.Element) -> str:
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


# --------------------------------------------------------------------------------- net file
@dataclass(frozen=True)
class Lane:
    lane_id: str
    length_m: float
    shape: tuple[Point, ...]


@dataclass(frozen=True)
class RouteLanes:
    """The lanes a vehicle drives through, internal lanes included, in order."""

    lanes: tuple[Lane, ...]

    @property
    def start_m(self) -> tuple[float, ...]:
        """Route distance at which each lane starts."""
        out, total = [], 0.0
        for lane in self.lanes:
            out.append(total)
            total += lane.length_m
        return tuple(out)

    @property
    def length_m(self) -> float:
        return sum(lane.length_m for lane in self.lanes)

    @property
    def lane_ids(self) -> tuple[str, ...]:
        return tuple(lane.lane_id for lane in self.lanes)

    def shape(self) -> list[Point]:
        """The joined centre line (consecutive duplicate points dropped)."""
        points: list[Point] = []
        for lane in self.lanes:
            for p in lane.shape:
                if not points or math.dist(points[-1], p) > 1e-9:
                    points.append(p)
        return points

    def locate(self, route_m: float) -> tuple[int, float]:
        """(lane index, position on that lane) of route distance ``route_m``."""
        starts = self.start_m
        for k in range(len(self.lanes) - 1, -1, -1):
            if route_m >= starts[k]:
                return k, min(route_m - starts[k], self.lanes[k].length_m)
        return 0, route_m

    def offset_of(self, point: Point) -> float:
        """Route distance of the point of the centre line nearest to ``point``."""
        return polyline_offset(self.shape(), point)


def polyline_offset(shape: Sequence[Point], point: Point) -> float:
    """Arc length along ``shape`` of its point nearest to ``point``."""
    best_d, best_s, walked = math.inf, 0.0, 0.0
    px, py = point
    for (ax, ay), (bx, by) in itertools.pairwise(shape):
        dx, dy = bx - ax, by - ay
        seg = math.hypot(dx, dy)
        t = 0.0 if seg == 0.0 else min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy)
                                                 / (seg * seg)))
        d = math.hypot(ax + t * dx - px, ay + t * dy - py)
        if d < best_d:
            best_d, best_s = d, walked + t * seg
        walked += seg
    return best_s


def _parse_shape(text: str) -> tuple[Point, ...]:
    out = []
    for pair in text.split():
        x, y = pair.split(",")[:2]
        out.append((float(x), float(y)))
    return tuple(out)


def read_route(net_file: Path, from_edge: str, to_edge: str) -> RouteLanes:
    """The lanes from ``from_edge``'s lane 0 through the junction to ``to_edge``'s lane 0,
    following the net file's connections and their ``via`` internal lanes."""
    try:
        root = ET.parse(net_file).getroot()
    except (OSError, ET.ParseError) as exc:
        raise WorldError(f"cannot read the SUMO network '{net_file}': {exc}") from exc
    lanes: dict[str, Lane] = {}
    for edge in root.iter("edge"):
        for lane in edge.iter("lane"):
            lanes[lane.get("id", "")] = Lane(lane.get("id", ""), float(lane.get("length", 0)),
                                             _parse_shape(lane.get("shape", "")))
    via: dict[tuple[str, str], str | None] = {}
    for c in root.iter("connection"):
        via[(f"{c.get('from')}_{c.get('fromLane')}", c.get("to", ""))] = c.get("via")
    route = [lanes[f"{from_edge}_0"]]
    current = route[0].lane_id
    while True:
        key = (current, to_edge)
        if key not in via:
            raise WorldError(f"the SUMO network has no connection from lane '{current}' to "
                             f"edge '{to_edge}' ({net_file})")
        nxt = via[key]
        if nxt is None:
            break
        route.append(lanes[nxt])
        current = nxt
    route.append(lanes[f"{to_edge}_0"])
    return RouteLanes(tuple(route))


# -------------------------------------------------------------------------------- the cache
@dataclass(frozen=True)
class SumoNetwork:
    directory: Path
    net_file: Path
    route_file: Path
    plan: JunctionPlan
    ego_route: RouteLanes       # ego_approach -> left turn -> ego_exit
    target_route: RouteLanes    # oncoming_approach -> straight -> oncoming_exit
    digest: str


def cache_root() -> Path:
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "contingency_ros" / "sumo"


def build_network(scenario: Scenario, drivers: SumoDrivers,
                  cache_dir: Path | None = None) -> SumoNetwork:
    """The network and route files of ``scenario`` (built once, then read from the cache)."""
    plan = JunctionPlan.from_scenario(scenario)
    inputs = {
        "nodes.nod.xml": plan.nodes_xml(),
        "edges.edg.xml": plan.edges_xml(),
        "connections.con.xml": plan.connections_xml(),
        ROUTE_FILE: routes_xml(scenario, drivers, (EGO_APPROACH, EGO_EXIT),
                               (ONCOMING_APPROACH, ONCOMING_EXIT)),
    }
    key = json.dumps({"sumo": sumo_version(), "netconvert": NETCONVERT_OPTIONS,
                      "files": inputs}, sort_keys=True)
    digest = hashlib.sha256(key.encode()).hexdigest()[:20]
    root = cache_root() if cache_dir is None else Path(cache_dir)
    directory = root / digest
    if not _cached(directory, inputs[ROUTE_FILE]):
        _build_into(directory, inputs)
    net = directory / NET_FILE
    return SumoNetwork(directory, net, directory / ROUTE_FILE, plan,
                       read_route(net, EGO_APPROACH, EGO_EXIT),
                       read_route(net, ONCOMING_APPROACH, ONCOMING_EXIT), digest)


def _file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _cached(directory: Path, routes: str) -> bool:
    """A complete, unaltered build: the net file as netconvert wrote it (its SHA-256 in
    ``NET_STAMP``) and the route file as expected."""
    try:
        return ((directory / NET_STAMP).read_text().strip()
                == _file_sha256(directory / NET_FILE)
                and (directory / ROUTE_FILE).read_text() == routes)
    except OSError:
        return False


def _build_into(directory: Path, inputs: dict[str, str]) -> None:
    """Run netconvert in a scratch folder beside ``directory`` and move it into place (a
    concurrent build of the same digest leaves one complete folder)."""
    try:
        directory.parent.mkdir(parents=True, exist_ok=True)
        scratch = Path(tempfile.mkdtemp(prefix=".build-", dir=directory.parent))
    except OSError as exc:
        raise WorldError(f"cannot write the SUMO network cache '{directory.parent}' ({exc}); "
                         f"set {CACHE_ENV} to a writable folder") from exc
    try:
        for name, text in inputs.items():
            (scratch / name).write_text(text)
        cmd = [str(netconvert_binary()), "-n", "nodes.nod.xml", "-e", "edges.edg.xml",
               "-x", "connections.con.xml", "-o", NET_FILE, *NETCONVERT_OPTIONS]
        env = dict(os.environ)
        home = sumo_home()
        if home:
            env["SUMO_HOME"] = home
        try:
            done = subprocess.run(cmd, cwd=scratch, env=env, capture_output=True, text=True,
                                  timeout=120, check=False)
        except (OSError, subprocess.SubprocessError) as exc:
            raise WorldError(f"netconvert could not run ({cmd[0]}): {exc}") from exc
        (scratch / "netconvert.log").write_text(done.stdout + done.stderr)
        if done.returncode != 0 or not (scratch / NET_FILE).is_file():
            raise WorldError(f"netconvert failed (exit {done.returncode}) building the SUMO "
                             f"network: {(done.stderr or done.stdout).strip()}")
        (scratch / NET_STAMP).write_text(_file_sha256(scratch / NET_FILE) + "\n")
        if directory.exists():
            shutil.rmtree(directory, ignore_errors=True)   # an incomplete or altered build
        try:
            os.replace(scratch, directory)
        except OSError:
            if not _cached(directory, inputs[ROUTE_FILE]):
                raise
    finally:
        if scratch.exists():
            shutil.rmtree(scratch, ignore_errors=True)
