"""PDM-Closed's selection: its proposals scored against the forecast (docs/scoring.md section 4).

Each tracked proposal is scored as NAVSIM's ``PDMScorer`` scores it inside the planner, against the
constant-velocity forecast (:mod:`.forecast`) instead of the scene's real future, and the first proposal
with the best score is the reference:

- ``"pdms"`` (NAVSIM v1.1): NC * DAC * (5 EP + 5 TTC + 2 C) / 12;
- ``"epdms"`` (NAVSIM v2): NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC) / 14, with HC = 1 (the
  planner scores without the ego's history) and without EC;

EP normalised among the proposals (:func:`rtw_drive.scoring.metrics.progress.group_progress`). The sub-scores
follow section 3 with these differences, all NAVSIM's:

- the agents are the forecast objects, the collided ones ignored from the start; the forecast spans 5 s, so
  the v1.1 TTC projections past 4 s meet the objects as forecast then (``"epdms"`` tests states up to
  3.1 s only); the stopped-agent test reads the t = 0 speed;
- red connectors are not agents for NC and TTC; for TLC (``"epdms"``) those red at t = 0 stay red for the
  whole horizon, and a proposal touching one at any state (t = 0 included) gets TLC = 0;
- the map tests are NAVSIM's: a footprint corner is on the drivable area when some drivable polygon holds
  it strictly; "several lanes" counts lane and connector polygons holding a corner; the centre is
  "on route" when an on-route lane polygon (:mod:`rtw_drive.scoring.route_lanes`) holds it; "in an intersection" is a
  point strictly inside an intersection-type drivable polygon (TTC tests the rear axle, DDC and LK the
  centre).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from rtw_drive.scenes.scene import DT, N_STATES, Scene
from rtw_drive.scenes.vehicle import EGO_FRONT
from rtw_drive.scoring.arc_length import locate_on_line
from rtw_drive.scoring.geometry import (
    EGO_HALF_LENGTH,
    EGO_HALF_WIDTH,
    EGO_RADIUS,
    area_polygon,
    ego_box_centers,
    ego_corners,
    lane_polygon,
    obb_intersect,
    relative_angle,
)
from rtw_drive.scoring.metrics import collision, progress
from rtw_drive.scoring.route_lanes import DEFAULT_ROUTE_LANES, on_route_lane_ids
from rtw_drive.scoring.tracking import HEADING, SPEED

from .forecast import Forecast

VERSIONS = ("pdms", "epdms")
#: TTC: projection offsets (states) of the ego footprint, and the last state tested per version.
TTC_PROJECTIONS = (0, 3, 6, 9)
TTC_LAST_STATE = {"pdms": N_STATES - 1, "epdms": N_STATES - 1 - max(TTC_PROJECTIONS)}
TTC_MOVING_SPEED = 5e-3
AHEAD_ANGLE = np.deg2rad(30.0)
BEHIND_ANGLE = np.deg2rad(150.0)
DDC_WINDOW = 10  # displacements t - 10 ... t
DDC_COMPLIANT, DDC_VIOLATION = 2.0, 6.0
LK_DISTANCE, LK_STEPS = 0.5, 20


@dataclass
class SelectionMap:
    """The map geometry the selection reads, built once per scene."""

    drivable: tuple[list, np.ndarray]  # road, intersection and car-park polygons (prepared) and their bounds
    lanes: tuple[list, np.ndarray]  # every lane and connector polygon
    on_route: tuple[list, np.ndarray]  # the on-route lane polygons
    intersections: tuple[list, np.ndarray]
    route: shapely.LineString

    @classmethod
    def from_scene(
        cls, scene: Scene, lane_polygons: list | np.ndarray | None = None, route_lanes: str = DEFAULT_ROUTE_LANES
    ) -> SelectionMap:
        """The map of ``scene``; ``lane_polygons``: the polygons of ``scene.lanes`` (in that order) if already built;
        ``route_lanes``: which on-route lanes DDC reads."""
        route_ids = set(on_route_lane_ids(scene, route_lanes))
        if lane_polygons is None:
            lane_polygons = [lane_polygon(lane) for lane in scene.lanes]
        lane_polys = list(lane_polygons)
        route = shapely.LineString(np.asarray(scene.route_centerline, dtype=np.float64))
        shapely.prepare(route)
        return cls(
            drivable=_layer([area_polygon(a) for a in scene.drivable_areas]),
            lanes=_layer(lane_polys),
            on_route=_layer([p for p, lane in zip(lane_polys, scene.lanes, strict=True) if lane.id in route_ids]),
            intersections=_layer([area_polygon(a) for a in scene.drivable_areas if a.kind == "intersection"]),
            route=route,
        )


def _layer(polygons: list) -> tuple[list, np.ndarray]:
    for poly in polygons:
        shapely.prepare(poly)
    return polygons, shapely.bounds(np.array(polygons, dtype=object)).reshape(-1, 4)


def _inside(polygons: list, bounds: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point, polygon) index pairs with the point strictly inside the polygon, for (M, 2) points."""
    if not len(polygons) or not len(xy):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    x, y = xy[:, 0], xy[:, 1]
    pts_out, polys_out = [], []
    for j, (poly, b) in enumerate(zip(polygons, bounds, strict=True)):
        cand = np.flatnonzero((x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3]))
        if len(cand):
            cand = cand[shapely.contains_xy(poly, x[cand], y[cand])]
            pts_out.append(cand)
            polys_out.append(np.full(len(cand), j))
    if not pts_out:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts_out), np.concatenate(polys_out)


def _any_inside(layer: tuple[list, np.ndarray], xy: np.ndarray) -> np.ndarray:
    out = np.zeros(len(xy), dtype=bool)
    out[_inside(*layer, xy)[0]] = True
    return out


@dataclass
class _Flags:
    off_road: np.ndarray  # (P, T) a corner outside every drivable polygon
    multi_lane: np.ndarray  # (P, T)
    off_route: np.ndarray  # (P, T) centre in no on-route lane polygon
    center_in_intersection: np.ndarray
    rear_in_intersection: np.ndarray
    far_from_route: np.ndarray  # (P, T) centre more than 0.5 m from the route centreline


def _flags(smap: SelectionMap, states: np.ndarray, corners: np.ndarray, centers: np.ndarray) -> _Flags:
    p, t = states.shape[:2]
    cxy = corners.reshape(-1, 2)
    off_road = ~_any_inside(smap.drivable, cxy).reshape(p, t, 4).all(axis=-1)
    pts, polys = _inside(*smap.lanes, cxy)
    counts = np.zeros((p * t, max(len(smap.lanes[0]), 1)), dtype=np.int64)
    np.add.at(counts, (pts // 4, polys), 1)
    multi = ((counts > 0).sum(axis=1) > 1) & ~(counts == 4).any(axis=1)
    mxy = centers.reshape(-1, 2)
    return _Flags(
        off_road=off_road,
        multi_lane=multi.reshape(p, t),
        off_route=~_any_inside(smap.on_route, mxy).reshape(p, t),
        center_in_intersection=_any_inside(smap.intersections, mxy).reshape(p, t),
        rear_in_intersection=_any_inside(smap.intersections, states[..., :2].reshape(-1, 2)).reshape(p, t),
        far_from_route=(shapely.distance(smap.route, shapely.points(mxy)) > LK_DISTANCE).reshape(p, t),
    )


def _box_hits(fc: Forecast, keep: np.ndarray, cx: np.ndarray, cy: np.ndarray, heading: np.ndarray, steps: np.ndarray):
    """(proposal, state, object) index triples where the ego box (P, T) centred at (cx, cy) touches forecast
    object ``keep[k]`` as forecast for state ``steps[t]``, and the object centres there."""
    obj = fc.centers(steps)[:, keep]  # (T, K, 2)
    dx = obj[None, ..., 0] - cx[..., None]
    dy = obj[None, ..., 1] - cy[..., None]
    reach = EGO_RADIUS + np.hypot(fc.half_length[keep], fc.half_width[keep]) + 1e-6
    i, t, k = np.nonzero(dx * dx + dy * dy <= reach * reach)  # circumscribed circles first
    o = obj[t, k]
    hit = obb_intersect(cx[i, t], cy[i, t], heading[i, t], EGO_HALF_LENGTH, EGO_HALF_WIDTH, o[:, 0], o[:, 1],
                        fc.heading[keep][k], fc.half_length[keep][k], fc.half_width[keep][k])  # fmt: skip
    return i[hit], t[hit], k[hit], o[hit]


def _no_collision(fc: Forecast, keep: np.ndarray, states: np.ndarray, centers: np.ndarray, flags: _Flags) -> np.ndarray:
    """NC (P,) against the forecast objects ``keep``."""
    p, t_len = states.shape[:2]
    if not len(keep):
        return np.ones(p)
    i, t, k, o = _box_hits(fc, keep, centers[..., 0], centers[..., 1], states[..., HEADING], np.arange(t_len))
    if not len(i):
        return np.ones(p)
    st = states[i, t]
    heading = st[:, HEADING]
    front = obb_intersect(st[:, 0] + EGO_FRONT * np.cos(heading), st[:, 1] + EGO_FRONT * np.sin(heading), heading, 0.0,
                          EGO_HALF_WIDTH, o[:, 0], o[:, 1], fc.heading[keep][k], fc.half_length[keep][k],
                          fc.half_width[keep][k])  # fmt: skip
    rel = relative_angle(st[:, 0], st[:, 1], heading, o[:, 0], o[:, 1])
    static = ~fc.is_agent[keep][k]
    cat = collision.classify_contacts(np.abs(st[:, SPEED]), fc.speed[keep][k], static, rel, front)
    values = collision.contact_values(cat, flags.multi_lane[i, t] | flags.off_road[i, t], static)
    first = collision.before_first_clear(i * len(keep) + k, t, values == 1.0)
    return collision.no_at_fault_collision(p, i[first], values[first])


def _ttc_violations(fc: Forecast, keep: np.ndarray, states: np.ndarray, centers: np.ndarray,
                    flags: _Flags) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(proposal, state) of the TTC violations that count (before the object's first harmless hit), all states."""
    if not len(keep):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    steps = np.arange(states.shape[1])
    speed = np.abs(states[..., SPEED])
    heading = states[..., HEADING]
    moving = speed >= TTC_MOVING_SPEED
    rows = []
    for j, k_step in enumerate(TTC_PROJECTIONS):
        shift = speed * k_step * DT
        cx = centers[..., 0] + shift * np.cos(heading)
        cy = centers[..., 1] + shift * np.sin(heading)
        i, t, k, o = _box_hits(fc, keep, cx, cy, heading, steps + k_step)
        on = moving[i, t]
        i, t, k, o = i[on], t[on], k[on], o[on]
        st = states[i, t]
        rel = relative_angle(st[:, 0], st[:, 1], st[:, HEADING], o[:, 0], o[:, 1])
        flag = flags.multi_lane[i, t] | flags.off_road[i, t] | flags.rear_in_intersection[i, t]
        violation = (rel < AHEAD_ANGLE) | (flag & ~(rel > BEHIND_ANGLE))
        rows.append((i, t, k, t * len(TTC_PROJECTIONS) + j, violation))
    i, t, k, order, violation = (np.concatenate(c) for c in zip(*rows, strict=True))
    counted = collision.before_first_clear(i * len(keep) + k, order, ~violation) & violation
    return i[counted], t[counted]


def _driving_direction(centers: np.ndarray, counted: np.ndarray) -> np.ndarray:
    step = np.zeros(counted.shape)
    step[:, 1:] = np.hypot(*np.moveaxis(np.diff(centers, axis=1), -1, 0))
    step = np.where(counted, step, 0.0)
    csum = np.concatenate([np.zeros((len(step), 1)), np.cumsum(step, axis=1)], axis=1)
    idx = np.arange(step.shape[1])
    window = csum[:, idx + 1] - csum[:, np.maximum(idx - DDC_WINDOW, 0)]
    worst = window.max(axis=1)
    return np.where(worst < DDC_COMPLIANT, 1.0, np.where(worst < DDC_VIOLATION, 0.5, 0.0))


def _lane_keeping(far: np.ndarray, in_intersection: np.ndarray) -> np.ndarray:
    run = np.zeros(far.shape[0], dtype=np.int64)
    ok = np.ones(far.shape[0])
    for t in range(far.shape[1]):
        run = np.where(in_intersection[:, t], run, np.where(far[:, t], run + 1, 0))
        ok[run >= LK_STEPS] = 0.0
    return ok


def _red_light(fc: Forecast, corners: np.ndarray) -> np.ndarray:
    if not len(fc.red_polygons):
        return np.ones(corners.shape[0])
    polys = shapely.polygons(corners)  # (P, T)
    touch = shapely.intersects(polys[..., None], fc.red_polygons[None, None, :]).any(axis=(1, 2))
    return np.where(touch, 0.0, 1.0)


class ForecastScorer:
    """Scores tracked proposals against the forecast; the map flags and contacts are computed once, for both
    versions.

    :param scene: the scene
    :param states: (P, 41, F) tracked states (fields of :mod:`rtw_drive.scoring.tracking`)
    :param forecast: the scene's forecast
    :param selection_map: the scene's :class:`SelectionMap` (built when not given)
    :param route_lanes: the on-route lanes of the map built when ``selection_map`` is not given
    """

    def __init__(self, scene: Scene, states: np.ndarray, forecast: Forecast, selection_map: SelectionMap | None = None,
                 route_lanes: str = DEFAULT_ROUTE_LANES):  # fmt: skip
        self.states = np.asarray(states, dtype=np.float64)
        smap = SelectionMap.from_scene(scene, route_lanes=route_lanes) if selection_map is None else selection_map
        self.forecast = forecast
        self.corners = ego_corners(self.states)
        self.centers = ego_box_centers(self.states)
        self.flags = _flags(smap, self.states, self.corners, self.centers)
        keep = np.flatnonzero(~forecast.collided)
        p = len(self.states)
        self.nc = _no_collision(forecast, keep, self.states, self.centers, self.flags)
        self.dac = np.where(self.flags.off_road.any(axis=1), 0.0, 1.0)
        self._ttc_rows = _ttc_violations(forecast, keep, self.states, self.centers, self.flags)
        ends = locate_on_line(smap.route, self.centers[:, [0, -1]].reshape(-1, 2))
        self.progress = np.maximum(ends[1::2] - ends[0::2], 0.0) if p else np.zeros(0)

    def ttc(self, last_state: int) -> np.ndarray:
        """TTC (P,) testing the states 0 ... ``last_state``."""
        i, t = self._ttc_rows
        out = np.ones(len(self.states))
        out[i[t <= last_state]] = 0.0
        return out

    def scores(self, version: str, comfort: np.ndarray | None = None, ep_rule: str | None = None) -> dict[str, np.ndarray]:
        """Sub-scores and the selection score, each (P,).

        :param version: "pdms" (NAVSIM v1.1's selection) or "epdms" (v2's)
        :param comfort: (P,) C of the proposals (required for "pdms")
        :param ep_rule: EP normalisation (default: the version's own; see :mod:`rtw_drive.scoring.metrics.progress`)
        :return: ``nc, dac, ttc, progress, ep, score``, plus ``comfort`` ("pdms") or ``ddc, tlc, lk`` ("epdms")
        """
        if version not in VERSIONS:
            raise ValueError(f"version must be one of {list(VERSIONS)}, got {version!r}")
        out = {"nc": self.nc, "dac": self.dac, "ttc": self.ttc(TTC_LAST_STATE[version]), "progress": self.progress}
        if version == "pdms":
            if comfort is None:
                raise ValueError("comfort is required for version='pdms'")
            m = self.nc * self.dac
            out["comfort"] = np.asarray(comfort, dtype=np.float64)
            out["ep"] = progress.group_progress(self.progress, m, ep_rule or "pdms")
            out["score"] = m * (5.0 * out["ep"] + 5.0 * out["ttc"] + 2.0 * out["comfort"]) / 12.0
            return out
        flags = self.flags
        out["ddc"] = _driving_direction(self.centers, flags.off_route & ~flags.center_in_intersection)
        out["tlc"] = _red_light(self.forecast, self.corners)
        out["lk"] = _lane_keeping(flags.far_from_route, flags.center_in_intersection)
        m = self.nc * self.dac * out["ddc"] * out["tlc"]
        out["ep"] = progress.group_progress(self.progress, m, ep_rule or "epdms")
        out["score"] = m * (5.0 * out["ep"] + 5.0 * out["ttc"] + 2.0 * out["lk"] + 2.0) / 14.0
        return out


def select(scores: np.ndarray) -> int:
    """Index of the first proposal with the best score."""
    return int(np.argmax(np.asarray(scores)))
