"""Mid-block crosswalk scenes: pedestrians crossing, about to cross or waiting ahead of the ego."""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.generator.context import _along, _background, _Ctx, _straight_urban
from rtw_drive.scenes.generator.traffic import _static, _walker
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR


def _crosswalk_scene(ctx: _Ctx, kind: str) -> None:
    rng = ctx.rng
    c, rm, _, ego_lane = _straight_urban(ctx, kind)
    ref = rm.info["ref"]
    ctx.v0 = c["limit"] * ctx.style.speed_factor * rng.uniform(0.7, 1.0)
    # far enough to stop at 2 m/s^2 for someone already crossing (closer, drivers would have slowed)
    d_min = max(12.0, ctx.v0**2 / 4.0 + 6.0)
    dist = float(rng.uniform(d_min, max(60.0, d_min + 15.0)))
    s_cw = ctx.s0 + EGO_FRONT + dist
    cw_w = float(rng.uniform(3.0, 4.0))
    d_r, d_l = rm.info["d_right"], rm.info["d_left"]
    pa = ref.interp_offset(np.array([s_cw - 0.5 * cw_w, s_cw + 0.5 * cw_w]), d_r - 1.5)
    pb = ref.interp_offset(np.array([s_cw + 0.5 * cw_w, s_cw - 0.5 * cw_w]), d_l + 1.5)
    poly = np.stack([np.concatenate([pa[0], pb[0]]), np.concatenate([pa[1], pb[1]])], axis=1)
    ctx.crosswalks.append(poly)
    ctx.meta["crosswalk_distance"] = round(dist, 3)
    n_peds = int(rng.integers(1, 6) if ctx.hard else rng.integers(1, 4))
    span = d_l - d_r
    for _ in range(n_peds):
        length, width = float(rng.uniform(0.45, 0.65)), float(rng.uniform(0.55, 0.75))
        speed = float(rng.uniform(1.0, 1.6))
        along = s_cw + rng.uniform(-0.35, 0.35) * cw_w
        from_right = rng.random() < 0.5
        u = rng.random()
        if u < 0.65:
            frac = float(rng.uniform(-0.4, 0.85))
            d_start = (
                (d_r - 0.8) + max(frac, 0.0) * (span + 1.6) if from_right else (d_l + 0.8) - max(frac, 0.0) * (span + 1.6)
            )
            t0 = max(-frac, 0.0) * 3.0
            remaining = (span + 1.6) * (1.0 - max(frac, 0.0))
            x, y, h = ref.interp_offset(np.array([along]), d_start)
            heading = float(h[0] + (np.pi / 2 if from_right else -np.pi / 2))
            st = _walker(float(x[0]), float(y[0]), heading, speed, t0, t0 + remaining / speed)
        else:
            d = (d_r - rng.uniform(0.8, 2.0)) if from_right else (d_l + rng.uniform(0.8, 2.0))
            x, y, h = ref.interp_offset(np.array([along]), d)
            st = _static(float(x[0]), float(y[0]), float(h[0] + (np.pi / 2 if from_right else -np.pi / 2)))
        ctx.add_other("pedestrian", length, width, st, "adult")
    keep = [(ctx.s0 - EGO_REAR - 8.0, ctx.s0 + EGO_FRONT + 8.0), (s_cw - 30.0, s_cw + 12.0)]
    _background(ctx, c, rm, ego_lane, keep, c["limit"] * rng.uniform(0.7, 0.95))
    # vehicles never stand on the crosswalk at t = 0 and do not drive through walking pedestrians:
    # background traffic near the crosswalk is removed (non-reactive agents cannot yield)
    ctx.vehs = [x for x, s in zip(ctx.vehs, _along(ref, ctx.vehs), strict=True) if not (-40.0 < s - s_cw < 15.0)]
