"""Footprints and one scene's map polygons, with shapely (docs/scoring.md sections 1 and 3).

Every polygon is tested on its own, as NAVSIM's occupancy map does: a point "in" a polygon is strictly inside
it (a point on its boundary is outside), and a corner lying on the shared edge of two road polygons is in
neither.
"""

from __future__ import annotations

import itertools

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from rtw_drive.scenes.scene import Agent, Lane, Scene
from rtw_drive.scoring.reference.constants import CENTER_OFFSET, EGO_FRONT, EGO_REAR, EGO_WIDTH, LIGHT_RED, ROUTE_LANES


# ---------------------------------------------------------------------------------------------- footprints
def ego_corners(x: float, y: float, h: float) -> list[tuple[float, float]]:
    """Ego box corners from the rear-axle pose: front-left, rear-left, rear-right, front-right (section 1)."""
    c, s = np.cos(h), np.sin(h)
    half = EGO_WIDTH / 2.0
    out = []
    for lon, lat in ((EGO_FRONT, half), (-EGO_REAR, half), (-EGO_REAR, -half), (EGO_FRONT, -half)):
        out.append((x + c * lon - s * lat, y + s * lon + c * lat))
    return out


def ego_polygon(x: float, y: float, h: float) -> Polygon:
    """The ego footprint at a rear-axle pose."""
    return Polygon(ego_corners(x, y, h))


def ego_center(x: float, y: float, h: float) -> tuple[float, float]:
    """The ego box centre, 1.461 m ahead of the rear axle."""
    return (x + np.cos(h) * CENTER_OFFSET, y + np.sin(h) * CENTER_OFFSET)


def line_position(line: LineString, x: float, y: float, tolerance: float = 1e-9) -> float:
    """Arc length of the point of ``line`` nearest to (x, y); among points equally near (within ``tolerance`` m, as
    on a line that runs back over itself) the one nearest the line's start (docs/scoring.md section 3)."""
    best: list[tuple[float, float]] = []  # (distance, arc length) per segment
    start = 0.0
    coords = list(line.coords)
    for (ax, ay), (bx, by) in itertools.pairwise(coords):
        dx, dy = bx - ax, by - ay
        length = float(np.hypot(dx, dy))
        r = 0.0 if length == 0.0 else min(max(((x - ax) * dx + (y - ay) * dy) / (length * length), 0.0), 1.0)
        best.append((float(np.hypot(x - (ax + r * dx), y - (ay + r * dy))), start + r * length))
        start += length
    if not best:
        return 0.0
    nearest = min(d for d, _ in best)
    return next(s for d, s in best if d <= nearest + tolerance)


def box_polygon(x: float, y: float, h: float, length: float, width: float) -> Polygon:
    """An oriented box from its centre."""
    c, s = np.cos(h), np.sin(h)
    hl, hw = length / 2.0, width / 2.0
    return Polygon([(x + c * a - s * b, y + s * a + c * b) for a, b in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))])


def agent_polygon(agent: Agent, t: int) -> Polygon | None:
    """The agent's box at step ``t``, None where it is not present."""
    if not bool(agent.valid[t]):
        return None
    x, y, h = agent.states[t, :3]
    return box_polygon(x, y, h, agent.length, agent.width)


def relative_angle(x: float, y: float, h: float, px: float, py: float) -> float:
    """Angle (radians, in [0, pi]) between the heading ``h`` at ``(x, y)`` and the direction to ``(px, py)``,
    from the arccos of the normalised dot product as nuPlan takes it; NaN when the two points coincide, which
    makes both "ahead" and "behind" false."""
    dx, dy = px - x, py - y
    norm = float(np.hypot(dx, dy))
    if norm == 0.0:
        return float("nan")
    with np.errstate(invalid="ignore"):
        return float(np.arccos(np.cos(h) * dx / norm + np.sin(h) * dy / norm))


# ---------------------------------------------------------------------------------------------- lanes
def _offset_polyline(points: np.ndarray, offsets: np.ndarray) -> list[tuple[float, float]]:
    """Each vertex moved to the left by its offset along the normal of the bisector of its two segments, divided
    by the cosine of half the turn (at most 2) so that both segments keep the offset."""
    out = []
    n = len(points)
    for i in range(n):
        d_in = points[max(i, 1)] - points[max(i, 1) - 1]
        d_out = points[min(i + 1, n - 1)] - points[min(i + 1, n - 1) - 1]
        t_in = d_in / max(np.hypot(*d_in), 1e-12)
        t_out = d_out / max(np.hypot(*d_out), 1e-12)
        bis = t_in + t_out
        bis = bis / max(np.hypot(*bis), 1e-12)
        cos_half = min(max(abs(float(bis @ t_in)), 0.5), 1.0)
        p = points[i] + np.array([-bis[1], bis[0]]) * offsets[i] / cos_half
        out.append((float(p[0]), float(p[1])))
    return out


def lane_polygon(lane: Lane) -> Polygon:
    """A lane's area: its left and right boundaries where both are given, else its centreline offset by half its
    per-vertex width to each side (mitred, flat ends); an invalid ring is repaired."""
    if lane.left_boundary is not None and lane.right_boundary is not None:
        ring = [tuple(p) for p in np.asarray(lane.left_boundary)] + [tuple(p) for p in np.asarray(lane.right_boundary)[::-1]]
    else:
        cl = np.asarray(lane.centerline, dtype=np.float64)
        half = np.asarray(lane.width, dtype=np.float64) / 2.0
        ring = _offset_polyline(cl, half) + _offset_polyline(cl, -half)[::-1]
    poly = Polygon(ring)
    if not poly.is_valid:
        parts = [g for g in shapely.get_parts(shapely.make_valid(poly)) if g.geom_type in ("Polygon", "MultiPolygon")]
        poly = shapely.union_all(parts) if parts else Polygon()
    return poly


def check_route_lanes(route_lanes: str) -> str:
    """``route_lanes`` if it is one of "roadblocks" and "listed" (ValueError otherwise)."""
    if not isinstance(route_lanes, str) or route_lanes not in ROUTE_LANES:
        raise ValueError(f"route_lanes must be one of {list(ROUTE_LANES)}, got {route_lanes!r}")
    return route_lanes


def _segment_at(points: list[tuple[float, float]], s: float) -> tuple[float, float]:
    """The direction of the polyline's segment that holds arc length ``s`` (a vertex belongs to the segment
    leaving it; beyond the end, the last segment)."""
    travelled = 0.0
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        length = float(np.hypot(x1 - x0, y1 - y0))
        if s < travelled + length:
            return (x1 - x0, y1 - y0)
        travelled += length
    (x0, y0), (x1, y1) = points[-2], points[-1]
    return (x1 - x0, y1 - y0)


def _nearest_segment(points: list[tuple[float, float]], point: Point) -> tuple[float, float]:
    """The direction of the polyline's segment nearest to ``point`` (the first of equally near ones)."""
    best, best_d = None, np.inf
    for p, q in itertools.pairwise(points):
        d = LineString([p, q]).distance(point) if p != q else Point(p).distance(point)
        if d < best_d:
            best, best_d = (q[0] - p[0], q[1] - p[1]), d
    return best


def runs_same_way(lane: Lane, other: Lane) -> bool:
    """Whether ``other`` runs the way ``lane`` does: at the point halfway along ``lane``'s centreline, its
    direction and that of ``other``'s centreline segment nearest to the point make an angle below 90 degrees."""
    mine = [(float(x), float(y)) for x, y in np.asarray(lane.centerline, dtype=np.float64)]
    theirs = [(float(x), float(y)) for x, y in np.asarray(other.centerline, dtype=np.float64)]
    line = LineString(mine)
    here = _segment_at(mine, line.length / 2.0)
    there = _nearest_segment(theirs, line.interpolate(line.length / 2.0))
    return here[0] * there[0] + here[1] * there[1] > 0.0


def on_route_lane_ids(scene: Scene, route_lanes: str = "roadblocks") -> list[int]:
    """The on-route lanes and connectors (DDC, TLC, PDM-Closed's red lights and starting lane), docs/scoring.md
    section 3. ``"listed"``: the scene's ``route_lane_ids`` (how the conformance fixtures handed scenes to
    NAVSIM). ``"roadblocks"`` (NAVSIM's rule, every lane of the route's road sections): those, every lane joined
    to one of the set by a left / right neighbour link and running the same way (repeated until nothing is
    added), and the connectors with a predecessor and a successor in the set. Order: the route's lanes in route
    order, then the others in the scene's lane order."""
    check_route_lanes(route_lanes)
    by_id = scene.lane_by_id
    listed = [int(i) for i in dict.fromkeys(scene.route_lane_ids) if i in by_id]
    if route_lanes == "listed":
        return listed
    inside = set(listed)
    grew = True
    while grew:
        grew = False
        for lane in scene.lanes:
            if lane.id in inside:
                continue
            for member in [by_id[i] for i in inside]:
                if lane.id in (member.left_neighbor, member.right_neighbor) and runs_same_way(member, lane):
                    inside.add(lane.id)
                    grew = True
                    break
    lanes_inside = set(inside)
    for lane in scene.lanes:
        if not lane.is_connector or lane.id in inside:
            continue
        if any(i in lanes_inside for i in lane.predecessors) and any(i in lanes_inside for i in lane.successors):
            inside.add(lane.id)
    return listed + [int(lane.id) for lane in scene.lanes if lane.id in inside and lane.id not in listed]


# ---------------------------------------------------------------------------------------------- the scene's map
class SceneMap:
    """One scene's polygons, built once and shared by its plans.

    :param scene: the scene
    :param route_lanes: which lanes are on route (:func:`on_route_lane_ids`): "roadblocks" (default) or "listed"
    """

    def __init__(self, scene: Scene, route_lanes: str = "roadblocks"):
        self.scene = scene
        self.route_lanes = check_route_lanes(route_lanes)
        self.drivable: list[Polygon] = []
        self.intersections: list[Polygon] = []
        for area in scene.drivable_areas:
            poly = Polygon(area.exterior, area.holes)
            if not poly.is_valid:
                poly = shapely.make_valid(poly)
            shapely.prepare(poly)
            self.drivable.append(poly)
            if area.kind == "intersection":
                self.intersections.append(poly)
        self.lanes = list(scene.lanes)
        self.lane_polys = [lane_polygon(lane) for lane in self.lanes]
        for poly in self.lane_polys:
            shapely.prepare(poly)
        self.poly_by_id = {lane.id: poly for lane, poly in zip(self.lanes, self.lane_polys, strict=True)}
        self.route_ids = on_route_lane_ids(scene, route_lanes)
        self.route_polys = [self.poly_by_id[i] for i in self.route_ids]
        self.route = LineString(np.asarray(scene.route_centerline, dtype=np.float64))
        lights = {light.lane_id: light for light in scene.traffic_lights}
        #: (lane id, polygon, states (41,)) of the on-route connectors that have a light
        self.route_lights = [
            (i, self.poly_by_id[i], np.asarray(lights[i].states))
            for i in self.route_ids
            if self.scene.lane_by_id[i].is_connector and i in lights
        ]

    def red_lights(self, t: int) -> list[tuple[int, Polygon]]:
        """The on-route connectors whose light is red at step ``t``."""
        return [(i, poly) for i, poly, states in self.route_lights if int(states[t]) == LIGHT_RED]

    def off_road(self, corners: list[tuple[float, float]]) -> bool:
        """DAC's test: some corner lies strictly inside no drivable polygon."""
        return any(not any(shapely.contains_xy(p, x, y) for p in self.drivable) for x, y in corners)

    def in_several_lanes(self, corners: list[tuple[float, float]]) -> bool:
        """More than one lane / connector polygon holds a corner, and none holds all four."""
        counts = [sum(bool(shapely.contains_xy(p, x, y)) for x, y in corners) for p in self.lane_polys]
        return sum(n > 0 for n in counts) > 1 and all(n != 4 for n in counts)

    def in_intersection(self, x: float, y: float) -> bool:
        """The point lies strictly inside an intersection polygon (lane connectors do not count)."""
        return any(shapely.contains_xy(p, x, y) for p in self.intersections)

    def in_route_lane(self, x: float, y: float) -> bool:
        """The point lies strictly inside an on-route lane or connector polygon."""
        return any(shapely.contains_xy(p, x, y) for p in self.route_polys)

    def route_distance(self, x: float, y: float) -> float:
        """Distance of a point to the route centreline."""
        return float(self.route.distance(Point(x, y)))

    def route_position(self, x: float, y: float) -> float:
        """Arc length of the point's projection on the route centreline."""
        return line_position(self.route, x, y)


__all__ = [
    "SceneMap",
    "agent_polygon",
    "box_polygon",
    "check_route_lanes",
    "ego_center",
    "ego_corners",
    "ego_polygon",
    "lane_polygon",
    "line_position",
    "on_route_lane_ids",
    "relative_angle",
    "runs_same_way",
]
