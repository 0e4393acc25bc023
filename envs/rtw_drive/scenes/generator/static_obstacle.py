"""Static-obstacle scenes: a row of parked cars with one sticking into the lane (sometimes a car park
beside it), or cones in the ego lane; the driver nudges around them when there is room.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.generator.context import _along, _background, _Ctx, _straight_urban
from rtw_drive.scenes.generator.traffic import _static, _vehicle_size
from rtw_drive.scenes.roads import Polyline
from rtw_drive.scenes.scene import (
    DrivableArea,
)
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH


def _static_scene(ctx: _Ctx, kind: str) -> None:
    rng = ctx.rng
    parked = rng.random() < 0.6
    c, rm, ego_i, ego_lane = _straight_urban(ctx, kind, shoulder_right=2.3 if parked else None)
    lanes = rm.info["lanes"]
    w = c["w"]
    # obstacles against the kerb side of the rightmost lane (parked cars) or in the ego lane (cones)
    if parked:
        ego_i = 0
        ego_lane = lanes[0]
        ctx.set_route([ego_lane])
        ctx.ego_group = ego_lane
    path = rm.paths[ego_lane]
    ctx.v0 = c["limit"] * ctx.style.speed_factor * rng.uniform(0.7, 1.0)
    dist = float(max(rng.uniform(20.0, 60.0), 3.5 * ctx.v0 + 8.0))
    s_obs = ctx.s0 + EGO_FRONT + dist
    half = 0.5 * w
    ctx.meta["obstacle"] = "parked_cars" if parked else "cones"
    if parked:
        # a row of cars parked in the 2.3 m parking strip; one of them sticks out into the lane
        s = s_obs - rng.uniform(15.0, 30.0)
        out = float(rng.uniform(0.3, 1.1))
        k_out = int(rng.integers(1, 3))
        for k in range(4):
            L, W, sub = _vehicle_size(rng, False)
            lat = -half - 2.3 + 0.5 * W + 0.2
            if k == k_out:
                lat = -half - 0.5 * W + out
                s_mark = s + 0.5 * L
            x, y, h = path.interp_offset(np.array([s + 0.5 * L]), lat)
            yaw = float(h[0] + (rng.uniform(0.05, 0.15) if k == k_out else rng.uniform(-0.03, 0.03)))
            ctx.add_other("vehicle", L, W, _static(float(x[0]), float(y[0]), yaw), f"parked_{sub}", nudge=True)
            s += L + rng.uniform(1.0, 4.0)
        ctx.meta["intrusion"] = round(out, 3)
        s_obs = s_mark
        if rng.random() < 0.4:
            _add_car_park(ctx, path, -half - 2.3, s_obs)
    else:
        side = -1.0 if rng.random() < 0.7 else 1.0
        intr = float(rng.uniform(0.4, 1.3))
        n_c = int(rng.integers(3, 7))
        for k in range(n_c):
            ramp = min(1.0, (k + 1) / 2.0)
            lat = side * (half - intr * ramp + 0.2)
            x, y, h = path.interp_offset(np.array([s_obs + 2.5 * k]), lat)
            ctx.add_other("static", 0.4, 0.4, _static(float(x[0]), float(y[0]), float(h[0])), "cone", nudge=True)
        ctx.meta["intrusion"] = round(intr, 3)
    # room to nudge: within the lane (0.3 m over the line) or into a free adjacent lane
    adj_left = ego_i + 1 < len(lanes) or bool(rm.info["opposite"])
    adj_right = ego_i > 0
    free_left = adj_left and rng.random() < 0.6
    room_l = half - 0.5 * EGO_WIDTH + (0.6 * w if free_left else 0.3)
    room_r = half - 0.5 * EGO_WIDTH + (0.6 * w if adj_right else 0.1)
    ctx.room = (room_l, room_r)
    keep = [(ctx.s0 - EGO_REAR - 8.0, s_obs + 30.0)]
    _background(ctx, c, rm, ego_lane, keep, c["limit"] * rng.uniform(0.7, 0.95))
    if free_left:
        # the driver only swerves into the left lane when it is free around the obstacle
        left_ids = [lanes[ego_i + 1]] if ego_i + 1 < len(lanes) else [rm.info["opposite"][0]]
        ref = rm.info["ref"]
        ctx.vehs = [
            x
            for x, s in zip(ctx.vehs, _along(ref, ctx.vehs), strict=True)
            if not (x.group in left_ids and -70.0 < s - s_obs < 70.0)
        ]
    ctx.meta["free_left"] = bool(free_left)


def _add_car_park(ctx: _Ctx, path: Polyline, d_edge: float, s_mid: float) -> None:
    """A car park beside the parking strip (drivable, typed "car_park") with cars parked nose-in.

    Bays are 2.5 m wide and 5.0 m deep (European standard bays); the lot is 12 m deep: one row of
    bays and a 6.5 m aisle.
    """
    rng = ctx.rng
    s_a, s_b = s_mid - rng.uniform(25.0, 40.0), s_mid + rng.uniform(5.0, 20.0)
    ss = np.array([s_a, s_b])
    xa, ya, _ = path.interp_offset(ss, d_edge)
    xb, yb, _ = path.interp_offset(ss[::-1], d_edge - 12.0)
    ring = np.stack([np.concatenate([xb, xa]), np.concatenate([yb, ya])], axis=1)
    ctx.rm.areas.append(DrivableArea(kind="car_park", exterior=ring))
    n_bays = int((s_b - s_a) // 2.5)
    for k in range(n_bays):
        if rng.random() < 0.5:
            continue
        L, W, sub = _vehicle_size(rng, False)
        if L > 5.0:
            continue
        x, y, h = path.interp_offset(np.array([s_a + 2.5 * (k + 0.5)]), d_edge - 12.0 + 0.5 * L + 0.3)
        yaw = float(h[0] + np.pi / 2 + rng.uniform(-0.05, 0.05))
        ctx.add_other("vehicle", L, W, _static(float(x[0]), float(y[0]), yaw), f"parked_{sub}")
    ctx.meta["car_park"] = True
