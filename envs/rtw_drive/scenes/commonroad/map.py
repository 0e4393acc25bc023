"""The lanelet network of one file in rtw_drive terms (:class:`_Map`: lanes, lanelet polygons, lights,
spatial queries, drivable areas of a set of lanelets), and the polygon rings of drivable areas.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

from rtw_drive.scenes.commonroad.drivable import MAP_TOLERANCE, drivable_pieces, lanelet_polygon, snap_boundaries
from rtw_drive.scenes.commonroad.reader import CommonRoadImportError
from rtw_drive.scenes.scene import DrivableArea, Lane


class _Map:
    """The lanelet network of one file in rtw_drive terms, shared by all queries of the file.

    Lane boundaries and lanelet polygons are those of :func:`~rtw_drive.scenes.commonroad.drivable.snap_boundaries`
    (neighbouring boundaries snapped together within ``tolerance``); ``raw_polygons`` keeps the lanelets as given.

    :param tolerance: metres, see :mod:`rtw_drive.scenes.commonroad.drivable`
    """

    def __init__(self, scenario: Any, path: Path, tolerance: float = MAP_TOLERANCE) -> None:
        network = scenario.lanelet_network
        self.path = path
        self.tolerance = tolerance
        connectors: dict[int, int] = {}
        for inter in network.intersections:
            for inc in inter.incomings:
                for name in ("outgoing_left", "outgoing_right", "outgoing_straight", "successors_left",
                             "successors_right", "successors_straight"):  # fmt: skip
                    for lid in getattr(inc, name, None) or ():
                        connectors[int(lid)] = int(inter.intersection_id)
        self.connectors = connectors
        speed_of_sign: dict[int, float] = {}
        for sign in network.traffic_signs:
            for element in sign.traffic_sign_elements:
                if element.traffic_sign_element_id.name == "MAX_SPEED" and element.additional_values:
                    with contextlib.suppress(ValueError):
                        speed_of_sign[int(sign.traffic_sign_id)] = float(element.additional_values[0])
        self.lanes: dict[int, Lane] = {}
        self.polygons: dict[int, Polygon] = {}
        self.lights: dict[int, Any] = {int(t.traffic_light_id): t for t in network.traffic_lights}
        self.light_of_lane: dict[int, int] = {}
        usable = [ll for ll in network.lanelets if len(ll.center_vertices) >= 2]
        given = {
            int(ll.lanelet_id): (np.asarray(ll.left_vertices, float), np.asarray(ll.right_vertices, float)) for ll in usable
        }
        snapped = snap_boundaries(given, tolerance)
        self.raw_polygons: dict[int, Polygon] = {lid: lanelet_polygon(*b) for lid, b in given.items()}
        for ll in usable:
            lid = int(ll.lanelet_id)
            left, right = given[lid]
            center = np.asarray(ll.center_vertices, float)
            n = min(len(left), len(right), len(center))
            width = np.linalg.norm(left[:n] - right[:n], axis=1) if n == len(center) else None
            if width is None:  # boundaries sampled differently from the centreline: resample the width
                s_c = _arclength(center)
                w = np.linalg.norm(left[:n] - right[:n], axis=1)
                width = np.interp(s_c, np.linspace(0.0, s_c[-1], n), w)
            width = np.maximum(width, 0.5)
            limits = [speed_of_sign[s] for s in getattr(ll, "traffic_signs", ()) if s in speed_of_sign]
            self.lanes[lid] = Lane(
                id=lid,
                centerline=center,
                width=width,
                speed_limit=min(limits) if limits else None,
                successors=[int(v) for v in ll.successor],
                predecessors=[int(v) for v in ll.predecessor],
                left_neighbor=int(ll.adj_left) if ll.adj_left is not None and ll.adj_left_same_direction else None,
                right_neighbor=int(ll.adj_right) if ll.adj_right is not None and ll.adj_right_same_direction else None,
                is_connector=lid in connectors,
                intersection_id=connectors.get(lid),
                left_boundary=snapped[lid][0],
                right_boundary=snapped[lid][1],
            )
            self.polygons[lid] = lanelet_polygon(*snapped[lid])
            for light_id in getattr(ll, "traffic_lights", ()) or ():
                self.light_of_lane[lid] = int(light_id)
        if not self.lanes:
            raise CommonRoadImportError(f"{path}: the lanelet network has no usable lanelet")
        for lane in self.lanes.values():  # drop references to lanelets that were skipped
            lane.successors = [v for v in lane.successors if v in self.lanes]
            lane.predecessors = [v for v in lane.predecessors if v in self.lanes]
            if lane.left_neighbor not in self.lanes:
                lane.left_neighbor = None
            if lane.right_neighbor not in self.lanes:
                lane.right_neighbor = None
        self.ids = np.array(sorted(self.lanes))
        self.tree = shapely.STRtree([self.polygons[i] for i in self.ids])
        self.centroids = np.array([self.lanes[i].centerline.mean(axis=0) for i in self.ids])
        self._areas: dict[tuple[int, ...], list[DrivableArea]] = {}

    def drivable_areas(self, keep: Iterable[int]) -> list[DrivableArea]:
        """The drivable areas of the lanelets ``keep``: the closed union of all of them, one "road" polygon per
        connected piece, and the closed union of the lane connectors among them, one "intersection" polygon per
        piece (:func:`~rtw_drive.scenes.commonroad.drivable.drivable_pieces`). Cached per set of lanelets: the
        queries of one file mostly share their crop."""
        key = tuple(sorted(keep))
        if key not in self._areas:
            road = drivable_pieces([self.polygons[i] for i in key], self.tolerance)
            areas = [DrivableArea("road", ext, holes) for ext, holes in _rings(road)]
            inter_ids = [i for i in key if self.lanes[i].is_connector]
            if inter_ids:
                inter = drivable_pieces([self.polygons[i] for i in inter_ids], self.tolerance)
                areas += [DrivableArea("intersection", ext, holes) for ext, holes in _rings(inter)]
            self._areas[key] = areas
        return self._areas[key]

    def lanes_within(self, xy: np.ndarray, radius: float) -> list[int]:
        hits = self.tree.query(shapely.Point(xy).buffer(radius))
        return [int(self.ids[h]) for h in sorted(hits)]

    def lane_at(self, xy: np.ndarray, heading: float) -> int | None:
        """The lanelet containing ``xy`` whose direction best matches ``heading`` (None off the map)."""
        hits = self.tree.query(shapely.Point(xy), predicate="intersects")
        best, best_cost = None, np.inf
        for h in hits:
            lid = int(self.ids[h])
            c = self.lanes[lid].centerline
            seg = np.diff(c, axis=0)
            d = np.linalg.norm(c[:-1] + 0.5 * seg - xy, axis=1)
            k = int(np.argmin(d))
            lane_heading = np.arctan2(seg[k, 1], seg[k, 0])
            cost = abs(_wrap(lane_heading - heading))
            if cost < best_cost:
                best, best_cost = lid, cost
        return best if best_cost < np.pi / 2 else None


def _arclength(line: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])


def _wrap(a: float | np.ndarray) -> Any:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _rings(geom: Any) -> list[tuple[np.ndarray, list[np.ndarray]]]:
    polys: Iterable[Polygon]
    if isinstance(geom, list):
        polys = geom
    elif isinstance(geom, Polygon):
        polys = [geom]
    elif isinstance(geom, MultiPolygon):
        polys = list(geom.geoms)
    else:  # GeometryCollection from make_valid / union
        polys = [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon)]
    out = []
    for p in polys:
        if p.is_empty or p.area < 1e-3:
            continue
        out.append((np.asarray(p.exterior.coords)[:-1], [np.asarray(r.coords)[:-1] for r in p.interiors]))
    return out
