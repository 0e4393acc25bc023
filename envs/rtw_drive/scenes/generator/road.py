"""Road scenes: free road, a lead vehicle cruising, braking or stopped (a queue), slower traffic beside,
and a vehicle cutting in from an adjacent lane.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.generator.context import _Ctx, _fill_lane, _road_context
from rtw_drive.scenes.generator.traffic import _T, _idm_params, _Veh, _vehicle_size
from rtw_drive.scenes.roads import build_road
from rtw_drive.scenes.scene import (
    N_STATES,
)
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR


def _road_scene(ctx: _Ctx, kind: str) -> None:
    rng, hard = ctx.rng, ctx.hard
    c = _road_context(rng, kind, hard)
    limit, w = c["limit"], c["w"]
    back = 60.0
    length = back + limit * 1.15 * 4.0 + 140.0
    rm = build_road(c["n"], w, limit, length, c["curvature"], c["n_opp"], c["sh_r"], c["sh_l"])
    ctx.rm = rm
    lanes = rm.info["lanes"]
    ego_i = rng.integers(0, len(lanes))
    ego_lane = lanes[ego_i]
    ctx.set_route([ego_lane])
    ctx.ego_group = ego_lane
    path = rm.paths[ego_lane]
    style = ctx.style
    v_cruise = limit * style.speed_factor
    s0 = back + rng.uniform(-5.0, 5.0)
    ctx.s0 = s0
    keep: dict[int, list[tuple[float, float]]] = {lid: [] for lid in lanes}
    ego_iv = (s0 - EGO_REAR - 3.0, s0 + EGO_FRONT + 3.0)
    for lid in lanes:
        keep[lid].append(ego_iv if lid != ego_lane else (s0 - EGO_REAR - 8.0, s0 + EGO_FRONT + 8.0))
    hw = (0.8, 2.0) if hard else (1.2, 3.5)
    ctx.meta["road"] = "highway" if c["highway"] else "urban"
    lead_front = None
    if kind == "road_free":
        ctx.v0 = v_cruise * rng.uniform(0.85, 1.02)
        keep[ego_lane].append((s0, s0 + 200.0))
    elif kind in ("road_lead_cruising", "road_lead_braking", "road_slower_beside", "road_cut_in"):
        v_lead = limit * rng.uniform(0.55, 1.0)
        if kind in ("road_slower_beside", "road_cut_in"):
            v_lead = v_cruise * rng.uniform(0.9, 1.0)
        ctx.v0 = max(0.0, v_lead * rng.uniform(0.9, 1.08))
        head = rng.uniform(0.9, 1.6) if hard else rng.uniform(1.2, 2.6)
        L, W, sub = _vehicle_size(rng, c["highway"])
        gap = 3.0 + ctx.v0 * head
        if kind in ("road_slower_beside",):
            gap += rng.uniform(20.0, 50.0)
        if kind == "road_cut_in":
            gap += ctx.v0 * rng.uniform(1.0, 2.0) + 10.0
        s_lead = s0 + EGO_FRONT + gap + 0.5 * L
        script = None
        if kind == "road_lead_braking":
            t_b = rng.uniform(0.3, 2.0)
            dec = rng.uniform(2.0, 4.0) if hard else rng.uniform(1.5, 3.0)
            script = np.where(_T >= t_b, -dec, np.nan)
            ctx.meta["lead_decel"] = round(float(dec), 3)
        lead = _Veh(path, s_lead, v_lead, v_lead, L, W, ego_lane, script=script, subtype=sub, **_idm_params(rng, hard))
        lead.lat = rng.uniform(-0.2, 0.2)
        ctx.vehs.append(lead)
        keep[ego_lane].append((s0, s_lead + 0.5 * L + 2.0))
        lead_front = s_lead + 0.5 * L
        _fill_lane(ctx, path, ego_lane, lead_front + 2.0, length - 20.0, v_lead, hw, keep[ego_lane], c["highway"], max_n=2)
    elif kind == "road_lead_stopped":
        v_ego = v_cruise * rng.uniform(0.7, 1.0)
        if c["highway"]:
            v_ego = min(v_ego, 25.0)
        ctx.v0 = v_ego
        dist = v_ego**2 / (2.0 * rng.uniform(1.0, 1.8)) + rng.uniform(8.0, 25.0)
        n_q = int(rng.integers(1, 4))
        s_q = s0 + EGO_FRONT + dist
        for _ in range(n_q):
            L, W, sub = _vehicle_size(rng, c["highway"])
            veh = _Veh(path, s_q + 0.5 * L, 0.0, 0.0, L, W, ego_lane, script=np.full(N_STATES, -8.0), subtype=sub)
            veh.lat = rng.uniform(-0.2, 0.2)
            ctx.vehs.append(veh)
            s_q += L + rng.uniform(1.5, 3.0)
        keep[ego_lane].append((s0, s_q + 30.0))
        ctx.meta["queue_length"] = n_q
    # the ego lane behind the ego: followers
    if rng.random() < 0.5:
        _fill_lane(ctx, path, ego_lane, 5.0, s0 - EGO_REAR - 8.0 - 3.0, ctx.v0, hw, keep[ego_lane], c["highway"], max_n=1)
    # other lanes
    for lid in lanes:
        if lid == ego_lane:
            continue
        v_l = limit * rng.uniform(0.6, 1.0)
        if kind == "road_slower_beside":
            v_l = ctx.v0 * rng.uniform(0.5, 0.85)
        _fill_lane(ctx, rm.paths[lid], lid, 0.0, length - 30.0, v_l, hw, keep[lid], c["highway"])
    for lid in rm.info["opposite"]:
        _fill_lane(ctx, rm.paths[lid], lid, 0.0, length - 30.0, limit * rng.uniform(0.7, 1.0), hw, [], c["highway"], max_n=4)
    if kind == "road_cut_in":
        _add_cut_in(ctx, lanes, ego_i, s0, lead_front, c)


def _add_cut_in(ctx: _Ctx, lanes: list[int], ego_i: int, s0: float, lead_front: float | None, c: dict) -> None:
    rng, hard, w = ctx.rng, ctx.hard, c["w"]
    sides = [j for j in (ego_i - 1, ego_i + 1) if 0 <= j < len(lanes)]
    j = int(rng.choice(sides))
    src = lanes[j]
    path = ctx.rm.paths[src]
    v = ctx.v0 * rng.uniform(1.0, 1.15) + rng.uniform(0.0, 2.0)
    head = rng.uniform(0.5, 1.1) if hard else rng.uniform(0.8, 1.6)
    L, W, sub = _vehicle_size(rng, c["highway"])
    s_c = s0 + EGO_FRONT + 3.0 + head * ctx.v0 + 0.5 * L
    # clear the source lane around the cutter
    ctx.vehs = [
        x for x in ctx.vehs if not (x.group == src and abs(x.s - s_c) < 0.5 * (x.length + L) + 8.0 + abs(x.v - v) * 4.0)
    ]
    t_c = rng.uniform(0.0, 1.0)
    dur = rng.uniform(2.5, 4.0)
    tt = np.clip((_T - t_c) / dur, 0.0, 1.0)
    sign = -1.0 if j > ego_i else 1.0  # lanes are numbered right to left
    lat = sign * w * (10 * tt**3 - 15 * tt**4 + 6 * tt**5)
    veh = _Veh(path, s_c, v, v, L, W, src, lat=lat, subtype=sub, **_idm_params(rng, hard))
    ctx.vehs.append(veh)
    ctx.meta["cut_in_side"] = "left" if sign < 0 else "right"
    # the lane the cutter goes into must leave it room: drop ego-lane vehicles it would run into
    if lead_front is not None:
        ctx.vehs = [
            x
            for x in ctx.vehs
            if not (x.group == lanes[ego_i] and x is not veh and x.s > s0 and x.s - s_c < 0.5 * (x.length + L) + v * 2.0)
        ]
