"""What one scene accumulates before it is assembled (:class:`_Ctx`), and the helpers the scene builders
share: road context, lanes filled with traffic, straight urban roads, background traffic.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.driver import DriverStyle, sample_style
from rtw_drive.scenes.generator.suites import _Stream
from rtw_drive.scenes.generator.traffic import _KMH, _idm_params, _Veh, _vehicle_size
from rtw_drive.scenes.roads import Polyline, RoadMap, build_road
from rtw_drive.scenes.scene import (
    TrafficLight,
)
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR


class _Ctx:
    """Everything one scene accumulates before it is assembled (internal)."""

    def __init__(self, rng: _Stream, hard: bool) -> None:
        self.rng = rng
        self.hard = hard
        self.rm = RoadMap()
        self.vehs: list[_Veh] = []
        self.others: list[tuple[str, float, float, np.ndarray, str | None, bool]] = []  # kind, L, W, states, subtype, nudge
        self.lights: list[TrafficLight] = []
        self.route_lights: list[tuple[float, np.ndarray]] = []
        self.crosswalks: list[np.ndarray] = []
        self.route_ids: list[int] = []
        self.route: Polyline | None = None
        self.limits: np.ndarray | None = None
        self.ego_group: int | None = None
        self.s0 = 0.0
        self.v0 = 0.0
        self.room = (0.0, 0.0)
        self.style: DriverStyle = sample_style(rng, hard)
        self.meta: dict = {}

    def set_route(self, lane_ids: list[int], route: Polyline | None = None) -> None:
        self.route_ids = list(lane_ids)
        self.route = self.rm.chain(lane_ids) if route is None else route
        by_id = {lane.id: lane for lane in self.rm.lanes}
        limits = {by_id[lid].speed_limit or 15.0 for lid in lane_ids}
        if len(limits) == 1:
            self.limits = np.full(len(self.route.xy), limits.pop())
            return
        # the speed limit at each route vertex: that of the nearest route lane
        lim = np.empty(len(self.route.xy))
        best = np.full(len(self.route.xy), np.inf)
        for lid in lane_ids:
            p = self.rm.paths[lid]
            s, d, _ = p.project(self.route.xy)
            inside = (s >= -0.5) & (s <= p.length + 0.5)
            dist = np.where(inside, np.abs(d), np.inf)
            upd = dist < best
            lim[upd] = by_id[lid].speed_limit or 15.0
            best[upd] = dist[upd]
        lim[~np.isfinite(best)] = by_id[lane_ids[0]].speed_limit or 15.0
        self.limits = lim

    def add_other(self, kind: str, length: float, width: float, states: np.ndarray, subtype=None, nudge=False) -> None:
        self.others.append((kind, length, width, states, subtype, nudge))


def _fill_lane(
    ctx: _Ctx,
    path: Polyline,
    group: int,
    s_from: float,
    s_to: float,
    speed: float,
    headway: tuple[float, float],
    keep_out: list[tuple[float, float]],
    highway: bool,
    lat_jitter: float = 0.2,
    max_n: int = 6,
) -> list[_Veh]:
    """Place background vehicles along a lane with time headways drawn from ``headway`` (s)."""
    rng = ctx.rng
    out = []
    s = s_from + rng.uniform(0.0, 15.0)
    while s < s_to and len(out) < max_n:
        L, W, sub = _vehicle_size(rng, highway)
        lo, hi = s - 0.5 * L, s + 0.5 * L
        if all(hi + 2.0 < a or lo - 2.0 > b for a, b in keep_out):
            v = max(speed * rng.uniform(0.9, 1.05), 0.0)
            lat = rng.uniform(-lat_jitter, lat_jitter)
            veh = _Veh(
                path, s, v, speed * rng.uniform(0.95, 1.1), L, W, group, lat=lat, subtype=sub, **_idm_params(rng, ctx.hard)
            )
            ctx.vehs.append(veh)
            out.append(veh)
            keep_out.append((lo, hi))
            s = hi
        gap = 2.0 + max(speed, 3.0) * rng.uniform(*headway)
        s += gap + 2.5
    return out


def _road_context(rng: _Stream, kind: str, hard: bool) -> dict:
    highway = kind.startswith("road") and rng.random() < 0.45
    if kind in ("crosswalk", "static_obstacle"):
        highway = False
    if highway:
        n = int(rng.integers(2, 5))
        w = float(rng.uniform(3.5, 3.75))
        limit = float(rng.choice([80.0, 100.0, 120.0])) * _KMH
        n_opp = 0
        sh_r, sh_l = float(rng.uniform(2.5, 3.0)), float(rng.uniform(0.5, 1.5))
        radius = float(rng.uniform(600.0, 2000.0))
    else:
        n = int(rng.choice([1, 2, 2, 3]))
        w = float(rng.uniform(3.0, 3.5))
        limit = float(rng.choice([30.0, 40.0, 50.0, 50.0])) * _KMH
        n_opp = int(rng.choice([1, 1, 2]))
        sh_r, sh_l = float(rng.uniform(0.3, 0.6)), 0.3
        radius = float(rng.uniform(150.0, 500.0))
    if kind in ("road_cut_in", "road_slower_beside") and n < 2:
        n = 2
    curved = rng.random() < 0.35 and kind != "crosswalk"
    curvature = (1.0 / radius) * (1 if rng.random() < 0.5 else -1) if curved else 0.0
    return dict(highway=highway, n=n, w=w, limit=limit, n_opp=n_opp, sh_r=sh_r, sh_l=sh_l, curvature=curvature)


def _straight_urban(ctx: _Ctx, kind: str, shoulder_right: float | None = None) -> tuple[dict, RoadMap, int, int]:
    rng = ctx.rng
    c = _road_context(rng, kind, ctx.hard)
    if shoulder_right is not None:
        c["sh_r"] = shoulder_right
    length = 60.0 + c["limit"] * 1.15 * 4.0 + 120.0
    rm = build_road(c["n"], c["w"], c["limit"], length, c["curvature"], c["n_opp"], c["sh_r"], c["sh_l"])
    ctx.rm = rm
    lanes = rm.info["lanes"]
    ego_i = int(rng.integers(0, len(lanes)))
    ctx.set_route([lanes[ego_i]])
    ctx.ego_group = lanes[ego_i]
    ctx.s0 = 60.0 + rng.uniform(-5.0, 5.0)
    ctx.meta["road"] = "urban"
    c["length"] = length
    return c, rm, ego_i, lanes[ego_i]


def _background(
    ctx: _Ctx, c: dict, rm: RoadMap, ego_lane: int, keep_ego: list[tuple[float, float]], v_ego_lane: float
) -> None:
    rng = ctx.rng
    hw = (0.8, 2.0) if ctx.hard else (1.2, 3.5)
    s0 = ctx.s0
    for lid in rm.info["lanes"]:
        ko = [(s0 - EGO_REAR - 3.0, s0 + EGO_FRONT + 3.0)]
        if lid == ego_lane:
            ko = list(keep_ego)
            _fill_lane(ctx, rm.paths[lid], lid, 0.0, c["length"] - 30.0, v_ego_lane, hw, ko, c["highway"], max_n=3)
        else:
            _fill_lane(
                ctx, rm.paths[lid], lid, 0.0, c["length"] - 30.0, c["limit"] * rng.uniform(0.6, 1.0), hw, ko, c["highway"]
            )
    for lid in rm.info["opposite"]:
        _fill_lane(
            ctx, rm.paths[lid], lid, 0.0, c["length"] - 30.0, c["limit"] * rng.uniform(0.7, 1.0), hw, [], c["highway"], max_n=4
        )


def _along(ref: Polyline, vehs: list[_Veh]) -> list[float]:
    """Arc length of each vehicle's position projected on ``ref`` (one interpolation per path, one projection)."""
    if not vehs:
        return []
    by_path: dict[int, list[int]] = {}
    for i, x in enumerate(vehs):
        by_path.setdefault(id(x.path), []).append(i)
    pts = np.empty((len(vehs), 2))
    for idx in by_path.values():
        x, y, _ = vehs[idx[0]].path.interp(np.array([vehs[i].s for i in idx]))
        pts[idx, 0], pts[idx, 1] = x, y
    s, _, _ = ref.project(pts)
    return s.tolist()
