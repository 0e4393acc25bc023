"""The on-route lanes that DDC, TLC and PDM-Closed (its starting lane, its red-light obstacles) read
(docs/scoring.md section 3, "on-route lanes"), for the two values of the scoring option ``route_lanes``:

- ``"roadblocks"`` (the default; NAVSIM's rule, which takes every lane of the road sections the route passes):
  the lanes the route follows (``scene.route_lane_ids``), every lane reachable from them through
  ``left_neighbor`` / ``right_neighbor`` links whose centreline runs the same way, and the lane connectors whose
  predecessor and successor both lie among those lanes;
- ``"listed"``: ``scene.route_lane_ids`` alone, which is how the conformance fixtures handed scenes to NAVSIM.

The ids come in a fixed order, which PDM-Closed's starting lane reads: the followed lanes in route order, then
the added lanes and connectors in the order of ``scene.lanes``.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.scene import Lane, Scene

#: The values of the ``route_lanes`` option; the first is the default.
ROUTE_LANES = ("roadblocks", "listed")
DEFAULT_ROUTE_LANES = ROUTE_LANES[0]


def check_route_lanes(route_lanes: str) -> str:
    """``route_lanes`` if it is one of :data:`ROUTE_LANES` (ValueError otherwise)."""
    if not isinstance(route_lanes, str) or route_lanes not in ROUTE_LANES:
        raise ValueError(f"route_lanes must be one of {list(ROUTE_LANES)}, got {route_lanes!r}")
    return route_lanes


def _direction_near(line: np.ndarray, point: np.ndarray) -> np.ndarray:
    """The direction (unnormalised) of the polyline's segment nearest to ``point``."""
    start, seg = line[:-1], np.diff(line, axis=0)
    length2 = np.einsum("ij,ij->i", seg, seg)
    t = np.clip(np.einsum("ij,ij->i", point - start, seg) / np.where(length2 > 0.0, length2, 1.0), 0.0, 1.0)
    gap = start + t[:, None] * seg - point
    return seg[int(np.argmin(np.einsum("ij,ij->i", gap, gap)))]


def same_direction(lane: Lane, other: Lane) -> bool:
    """Whether ``other`` runs the same way as ``lane``: at the point halfway along ``lane``'s centreline, the
    directions of the two centrelines (``other``'s segment nearest to that point) make an angle below 90 degrees."""
    a = np.asarray(lane.centerline, dtype=np.float64)
    b = np.asarray(other.centerline, dtype=np.float64)
    seg = np.diff(a, axis=0)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    half = 0.5 * arc[-1]
    mid = np.array([np.interp(half, arc, a[:, 0]), np.interp(half, arc, a[:, 1])])
    j = min(int(np.searchsorted(arc, half, side="right")) - 1, len(seg) - 1)
    return float(seg[max(j, 0)] @ _direction_near(b, mid)) > 0.0


def on_route_lane_ids(scene: Scene, route_lanes: str = DEFAULT_ROUTE_LANES) -> tuple[int, ...]:
    """The on-route lane and connector ids of ``scene`` under ``route_lanes`` (see the module docstring)."""
    check_route_lanes(route_lanes)
    lanes = scene.lane_by_id
    listed = tuple(dict.fromkeys(int(i) for i in scene.route_lane_ids if i in lanes))
    if route_lanes == "listed":
        return listed
    members = set(listed)
    todo = list(listed)
    while todo:
        lane = lanes[todo.pop()]
        for n in (lane.left_neighbor, lane.right_neighbor):
            if n is not None and n in lanes and n not in members and same_direction(lane, lanes[n]):
                members.add(n)
                todo.append(n)
    joining = {
        lane.id
        for lane in scene.lanes
        if lane.is_connector and any(p in members for p in lane.predecessors) and any(s in members for s in lane.successors)
    }
    added = members | joining
    return listed + tuple(int(lane.id) for lane in scene.lanes if lane.id in added and lane.id not in listed)
