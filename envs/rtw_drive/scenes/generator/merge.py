"""Merge scenes: the ego merges from an on-ramp into a gap, or a ramp vehicle merges in front of it."""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.generator.context import _Ctx, _fill_lane
from rtw_drive.scenes.generator.traffic import _KMH, _idm_params, _Veh, _vehicle_size
from rtw_drive.scenes.roads import Polyline, build_merge
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR


def _merge_scene(ctx: _Ctx, kind: str) -> None:
    rng, hard = ctx.rng, ctx.hard
    highway = rng.random() < 0.6
    n = int(rng.integers(1, 4))
    w = float(rng.uniform(3.5, 3.75) if highway else rng.uniform(3.0, 3.5))
    limit = float(rng.choice([80.0, 100.0]) if highway else rng.choice([50.0, 60.0])) * _KMH
    merge_start = 60.0 + rng.uniform(20.0, 70.0)
    merge_len = float(rng.uniform(50.0, 90.0) if highway else rng.uniform(30.0, 50.0))
    length = merge_start + merge_len + limit * 4.0 + 80.0
    rm = build_merge(n, w, limit, length, merge_start, merge_len)
    ctx.rm = rm
    ramp, lanes = rm.info["ramp"], rm.info["lanes"]
    ctx.meta["road"] = "highway" if highway else "urban"
    hw = (0.8, 1.8) if hard else (1.2, 3.0)
    ego_on_ramp = rng.random() < 0.5
    ctx.meta["ego_on_ramp"] = bool(ego_on_ramp)
    v_main = limit * rng.uniform(0.75, 1.0)
    if ego_on_ramp:
        ramp_path = rm.paths[ramp]
        main_end = rm.paths[lanes[0]].xy[-1]
        route = Polyline(np.concatenate([ramp_path.xy, main_end[None]], axis=0))
        ctx.set_route([ramp, lanes[0]], route)
        ctx.ego_group = ramp
        ctx.s0 = float(rng.uniform(55.0, merge_start + 0.3 * merge_len))
        ctx.v0 = v_main * rng.uniform(0.75, 1.0)
        # the target lane: a gap of 2.5-5 s opens where the ego merges
        t_merge = max(merge_start + 0.6 * merge_len - ctx.s0, 0.0) / max(ctx.v0, 1.0)
        x_merge = ctx.s0 + ctx.v0 * t_merge
        gap = v_main * (rng.uniform(2.0, 3.5) if hard else rng.uniform(3.0, 5.0))
        keep = [(x_merge - v_main * t_merge - 0.6 * gap, x_merge - v_main * t_merge + 0.4 * gap)]
        _fill_lane(ctx, rm.paths[lanes[0]], lanes[0], 0.0, length - 30.0, v_main, hw, keep, highway, max_n=5)
        # the cars directly behind the gap are slower than the merging ego (they let it in)
    else:
        ctx.set_route([lanes[0]])
        ctx.ego_group = lanes[0]
        ctx.s0 = float(rng.uniform(55.0, merge_start - 10.0))
        ctx.v0 = v_main * rng.uniform(0.85, 1.05)
        # a vehicle on the ramp ahead of the ego merges in front of it
        L, W, sub = _vehicle_size(rng, highway)
        head = rng.uniform(0.8, 1.4) if hard else rng.uniform(1.2, 2.2)
        s_m = ctx.s0 + EGO_FRONT + 3.0 + head * ctx.v0 + 0.5 * L
        v_m = ctx.v0 * rng.uniform(0.9, 1.05)
        ctx.vehs.append(_Veh(rm.chain([ramp]), s_m, v_m, v_m, L, W, ramp, subtype=sub, **_idm_params(rng, hard)))
        keep = [(ctx.s0 - EGO_REAR - 8.0, s_m + 0.5 * L + max(v_m, 3.0) * 4.0 + 10.0)]
        _fill_lane(ctx, rm.paths[lanes[0]], lanes[0], 0.0, length - 30.0, v_main, hw, keep, highway, max_n=4)
    ego_lo, ego_hi = ctx.s0 - EGO_REAR - 3.0, ctx.s0 + EGO_FRONT + 3.0
    for lid in lanes[1:]:
        _fill_lane(
            ctx, rm.paths[lid], lid, 0.0, length - 30.0, limit * rng.uniform(0.75, 1.0), hw, [(ego_lo, ego_hi)], highway
        )
    ctx.vehs = [x for x in ctx.vehs if x.group != ctx.ego_group or x.s > ctx.s0 or (x.group == ramp and not ego_on_ramp)]
