"""Footprints and map polygons of the reference scorer: ego and agent boxes, lane polygons, the pieces of
lanes that run in the route's direction, and :class:`_Map`, one scene's polygons built once and shared
by its plans.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Point, Polygon
from shapely.ops import unary_union

from rtw_drive.scenes.scene import N_STATES, Agent, Lane, Scene
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH
from rtw_drive.scoring.reference.constants import (
    CENTER_OFFSET,
    LK_DIST,
    _wrap,
)


def ego_corners(x: float, y: float, h: float) -> list[tuple[float, float]]:
    """Ego box corners from the rear-axle pose: front-left, rear-left, rear-right, front-right."""
    c, s = np.cos(h), np.sin(h)
    hw = EGO_WIDTH / 2
    out = []
    for lon, lat in ((EGO_FRONT, hw), (-EGO_REAR, hw), (-EGO_REAR, -hw), (EGO_FRONT, -hw)):
        out.append((x + c * lon - s * lat, y + s * lon + c * lat))
    return out


def ego_polygon(x: float, y: float, h: float) -> Polygon:
    return Polygon(ego_corners(x, y, h))


def ego_center(x: float, y: float, h: float) -> tuple[float, float]:
    return (x + np.cos(h) * CENTER_OFFSET, y + np.sin(h) * CENTER_OFFSET)


def agent_polygon(agent: Agent, t: int) -> Polygon | None:
    """The agent's box at step ``t``, or None where it is not present."""
    if not bool(agent.valid[t]):
        return None
    x, y, h = agent.states[t, :3]
    c, s = np.cos(h), np.sin(h)
    hl, hw = agent.length / 2, agent.width / 2
    pts = [(x + c * a - s * b, y + s * a + c * b) for a, b in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]
    return Polygon(pts)


def _offset_vertices(points: np.ndarray, offsets: np.ndarray) -> list[tuple[float, float]]:
    """Each vertex moved to the left by its offset along the bisector normal of its two segments, scaled by
    1 / cos(half the turn) so that the offset is kept from both segments (scale at most 2)."""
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
        normal = np.array([-bis[1], bis[0]])
        p = points[i] + normal * offsets[i] / cos_half
        out.append((float(p[0]), float(p[1])))
    return out


def _valid_polygon(ring: list) -> Polygon:
    poly = Polygon(ring)
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
        parts = [g for g in shapely.get_parts(poly) if g.geom_type in ("Polygon", "MultiPolygon")]
        poly = unary_union(parts) if parts else Polygon()
    return poly


def lane_polygon(lane: Lane) -> Polygon:
    """The lane's area: its left and right boundaries when given, else the centreline offset by half its
    (per-vertex) width to each side, mitred, with flat ends."""
    if lane.left_boundary is not None and lane.right_boundary is not None:
        ring = [tuple(p) for p in np.asarray(lane.left_boundary)] + [tuple(p) for p in np.asarray(lane.right_boundary)[::-1]]
    else:
        cl = np.asarray(lane.centerline, dtype=np.float64)
        half = np.asarray(lane.width, dtype=np.float64) / 2.0
        ring = _offset_vertices(cl, half) + _offset_vertices(cl, -half)[::-1]
    return _valid_polygon(ring)


def _relative_angle_deg(ego_x: float, ego_y: float, ego_h: float, px: float, py: float) -> float:
    """|angle| of the point (px, py) seen from the ego rear axle, against the ego heading, in degrees."""
    return abs(np.degrees(_wrap(np.arctan2(py - ego_y, px - ego_x) - ego_h)))


def _route_heading(route: LineString, pt: Point) -> float:
    """Heading of the route at the projection of ``pt`` (0.5 m chord)."""
    s = route.project(pt)
    a = route.interpolate(max(s - 0.25, 0.0))
    b = route.interpolate(s + 0.25)
    return float(np.arctan2(b.y - a.y, b.x - a.x))


def _same_direction_pieces(lane: Lane, poly: Polygon, route: LineString) -> list:
    """The pieces of a lane's polygon whose centreline segment runs within 90 degrees of the route."""
    cl = np.asarray(lane.centerline, dtype=np.float64)
    ok = []
    for i in range(len(cl) - 1):
        d = cl[i + 1] - cl[i]
        mid = Point((cl[i] + cl[i + 1]) / 2)
        ok.append(abs(_wrap(np.arctan2(d[1], d[0]) - _route_heading(route, mid))) < np.pi / 2)
    if not any(ok):
        return []
    half = np.asarray(lane.width, dtype=np.float64) / 2.0
    left, right = _offset_vertices(cl, half), _offset_vertices(cl, -half)
    quads = [_valid_polygon([left[i], left[i + 1], right[i + 1], right[i]]) for i in range(len(cl) - 1) if ok[i]]
    if lane.left_boundary is not None and lane.right_boundary is not None:
        if all(ok):
            return [poly]
        return [poly.intersection(unary_union(quads).buffer(1.0))]
    return quads


class _Map:
    """Shapely polygons of one scene, built once per scene and shared by its plans."""

    def __init__(self, scene: Scene):
        self.scene = scene
        areas = []
        for a in scene.drivable_areas:
            poly = Polygon(a.exterior, a.holes)
            areas.append(poly if poly.is_valid else shapely.make_valid(poly))
        self.drivable = unary_union(areas)
        self.lanes = list(scene.lanes)
        self.lane_polys = [lane_polygon(lane) for lane in self.lanes]
        connectors = [p for p, lane in zip(self.lane_polys, self.lanes, strict=True) if lane.is_connector]
        inter = [p for p, a in zip(areas, scene.drivable_areas, strict=True) if a.kind == "intersection"]
        self.intersection = unary_union(inter + connectors) if inter or connectors else Polygon()
        self.centerlines = MultiLineString([np.asarray(lane.centerline) for lane in self.lanes])
        self.route = LineString(scene.route_centerline)
        pieces = []
        for lane, poly in zip(self.lanes, self.lane_polys, strict=True):
            pieces.extend(_same_direction_pieces(lane, poly, self.route))
        self.same_direction = unary_union(pieces) if pieces else Polygon()
        for geom in (self.drivable, self.intersection, self.same_direction, *self.lane_polys):
            shapely.prepare(geom)
        route_ids = set(scene.route_lane_ids)
        lights = {t.lane_id: t for t in scene.traffic_lights}
        self.route_lights = [
            (lights[lane.id], poly)
            for lane, poly in zip(self.lanes, self.lane_polys, strict=True)
            if lane.is_connector and lane.id in route_ids and lane.id in lights
        ]
        # agent boxes per agent and step (None where absent); agents touching the ego at t = 0 are ignored
        ego0 = ego_polygon(*scene.ego.pose)
        self.agent_radius = [float(np.hypot(a.length, a.width)) / 2.0 for a in scene.agents]
        self.agent_polys = []
        for agent in scene.agents:
            polys = [agent_polygon(agent, t) for t in range(N_STATES)]
            if polys[0] is not None and polys[0].intersects(ego0):
                polys = [None] * N_STATES
            self.agent_polys.append(polys)

    def corners_off_road(self, corners: list[tuple[float, float]]) -> bool:
        return any(not shapely.contains_xy(self.drivable, x, y) for x, y in corners)

    def in_multiple_lanes(self, corners: list[tuple[float, float]]) -> bool:
        counts = [sum(bool(shapely.intersects_xy(poly, x, y)) for x, y in corners) for poly in self.lane_polys]
        return sum(n > 0 for n in counts) > 1 and all(n != 4 for n in counts)

    def in_intersection(self, x: float, y: float) -> bool:
        return bool(shapely.contains_xy(self.intersection, x, y))

    def in_route_direction_lane(self, x: float, y: float) -> bool:
        return bool(shapely.contains_xy(self.same_direction, x, y))

    def far_from_centerlines(self, x: float, y: float) -> bool:
        return not self.centerlines.dwithin(Point(x, y), LK_DIST)
