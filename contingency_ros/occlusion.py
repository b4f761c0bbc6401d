"""Static occluders: what blocks the sensors' line of sight (``perception.occluders``).

An occluder is a closed polygon in the ``map`` frame (x east, y north, metres; the intersection
centred on the origin: docs/scenario.md), its last vertex repeating its first. A target is seen
only when the segment from the ego's centre to the target's centre crosses no occluder edge and
the target's centre lies inside no occluder:

    visible(e, t) = not any_k [ segment(e, t) meets an edge of polygon k  or  t inside polygon k ]

Two segments p1p2 and q1q2 meet when each one's end points are not strictly on the same side of
the other's line: cross(p2 - p1, q1 - p1) * cross(p2 - p1, q2 - p1) <= 0 and
cross(q2 - q1, p1 - q1) * cross(q2 - q1, p2 - q1) <= 0, collinear pairs excepted (a line of
sight that grazes an edge along its length is a set of measure zero).

Plain numpy, no simulator: the scenario loader checks polygons with it (``polygon_problem``) and
``perception.Perception`` asks it which targets are visible (``line_of_sight``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Polygon = Sequence[Sequence[float]] | FloatArray


def edges(polygon: Polygon) -> tuple[FloatArray, FloatArray]:
    """Start and end points [E, 2] of a closed polygon's edges."""
    v = np.asarray(polygon, dtype=np.float64)
    return v[:-1], v[1:]


def _cross(ax: FloatArray, ay: FloatArray, bx: FloatArray, by: FloatArray) -> FloatArray:
    return ax * by - ay * bx


def segments_meet(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray,
                  ) -> NDArray[np.bool_]:
    """Whether segment p1p2 meets segment q1q2, elementwise over broadcast [..., 2] points."""
    rx, ry = p2[..., 0] - p1[..., 0], p2[..., 1] - p1[..., 1]
    sx, sy = q2[..., 0] - q1[..., 0], q2[..., 1] - q1[..., 1]
    d1 = _cross(rx, ry, q1[..., 0] - p1[..., 0], q1[..., 1] - p1[..., 1])
    d2 = _cross(rx, ry, q2[..., 0] - p1[..., 0], q2[..., 1] - p1[..., 1])
    d3 = _cross(sx, sy, p1[..., 0] - q1[..., 0], p1[..., 1] - q1[..., 1])
    d4 = _cross(sx, sy, p2[..., 0] - q1[..., 0], p2[..., 1] - q1[..., 1])
    collinear = (d1 == 0.0) & (d2 == 0.0)
    return (d1 * d2 <= 0.0) & (d3 * d4 <= 0.0) & ~collinear


def inside(x: FloatArray, y: FloatArray, polygon: Polygon) -> NDArray[np.bool_]:
    """Whether points (x, y) (any shape) lie inside a closed polygon (even-odd rule)."""
    a, b = edges(polygon)
    px, py = np.asarray(x, dtype=np.float64)[..., None], np.asarray(y, dtype=np.float64)[..., None]
    straddles = (a[:, 1] > py) != (b[:, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    crossings = straddles & (px < x_at)
    return np.asarray(crossings.sum(axis=-1) % 2 == 1)


def line_of_sight(ex: FloatArray, ey: FloatArray, tx: FloatArray, ty: FloatArray,
                  polygons: Sequence[Polygon]) -> NDArray[np.bool_]:
    """Which targets [B, N] (centres tx, ty) the ego of each environment [B] (centre ex, ey)
    sees past every polygon."""
    tx, ty = np.asarray(tx, dtype=np.float64), np.asarray(ty, dtype=np.float64)
    visible = np.ones(tx.shape, dtype=bool)
    if not polygons:
        return visible
    e = np.stack(np.broadcast_arrays(np.asarray(ex, dtype=np.float64)[:, None],
                                     np.asarray(ey, dtype=np.float64)[:, None]), axis=-1)
    t = np.stack((tx, ty), axis=-1)                       # [B, N, 2]
    e = np.broadcast_to(e, t.shape)
    for polygon in polygons:
        a, b = edges(polygon)                             # [E, 2]
        meets = segments_meet(e[..., None, :], t[..., None, :], a, b).any(axis=-1)
        visible &= ~meets & ~inside(tx, ty, polygon)
    return visible


def polygon_problem(polygon: Polygon) -> str | None:
    """Why a polygon cannot be an occluder (not closed, too few vertices, no area, or
    self-intersecting), or None."""
    v = np.asarray(polygon, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2:
        return "every vertex must be a pair [x, y] of metres"
    if v.shape[0] < 4:
        return ("needs at least three vertices and the first repeated at the end, got "
                f"{v.shape[0]} points")
    if not np.array_equal(v[0], v[-1]):
        return (f"is not closed: the last vertex {v[-1].tolist()} must repeat the first "
                f"{v[0].tolist()}")
    ring = v[:-1]
    if np.unique(ring, axis=0).shape[0] != ring.shape[0]:
        return "repeats a vertex (only the closing one may repeat the first)"
    a, b = edges(v)
    n = a.shape[0]
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue                                  # neighbours through the closing vertex
            if segments_meet(a[i], b[i], a[j], b[j]):
                return f"intersects itself: edges {i} and {j} cross"
    x, y = ring[:, 0], ring[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    if abs(area) < 1e-9:
        return "has no area"
    return None
