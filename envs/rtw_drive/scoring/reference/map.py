"""Footprints and one scene's map polygons, with shapely (docs/scoring.md sections 1 and 3).

Every polygon is tested on its own, as NAVSIM's occupancy map does: a point "in" a polygon is strictly inside
it (a point on its boundary is outside), and a corner lying on the shared edge of two road polygons is in
neither.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from rtw_drive.scenes.scene import Agent, Lane, Scene
from rtw_drive.scoring.reference.constants import CENTER_OFFSET, EGO_FRONT, EGO_REAR, EGO_WIDTH, LIGHT_RED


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


def on_route_lane_ids(scene: Scene) -> list[int]:
    """The on-route lanes and connectors (DDC, TLC, PDM-Closed's red lights and starting lane): the scene's
    ``route_lane_ids``, in route order, which is what NAVSIM was handed as its on-route lanes in the conformance
    fixtures (taking the lanes beside the route as well disagrees with them on lane changes)."""
    return list(dict.fromkeys(scene.route_lane_ids))


# ---------------------------------------------------------------------------------------------- the scene's map
class SceneMap:
    """One scene's polygons, built once and shared by its plans.

    :param scene: the scene
    """

    def __init__(self, scene: Scene):
        self.scene = scene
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
        self.route_ids = on_route_lane_ids(scene)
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
        return float(self.route.project(Point(x, y)))


__all__ = [
    "SceneMap",
    "agent_polygon",
    "box_polygon",
    "ego_center",
    "ego_corners",
    "ego_polygon",
    "lane_polygon",
    "on_route_lane_ids",
    "relative_angle",
]
