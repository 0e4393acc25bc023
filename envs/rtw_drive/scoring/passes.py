"""The sub-score passes over tracked states, all plans of all scenes at once: the map flags (DAC, DDC,
intersections), agent contacts (NC) and projected contacts (TTC), red lights (TLC), lane keeping (LK),
progress, extended comfort (EC) and the open-loop keys on the raw plans.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely

from rtw_drive.scenes.scene import N_PLAN, N_STATES, PLAN_STEP
from rtw_drive.scenes.vehicle import EGO_FRONT
from rtw_drive.scoring.aggregation import CONVENTIONS, _comfort_inputs
from rtw_drive.scoring.batch import DT, _Batch, _to_world
from rtw_drive.scoring.geometry import (
    EGO_HALF_LENGTH,
    EGO_HALF_WIDTH,
    EGO_RADIUS,
    MASK_IN,
    MASK_MIXED,
    ego_box_centers,
    ego_corners,
    obb_intersect,
    relative_angle,
)
from rtw_drive.scoring.metrics import (
    collision,
    comfort,
    direction,
    drivable,
    endpoint,
    extended_comfort,
    lane_keeping,
    open_loop,
    traffic_light,
    ttc,
)
from rtw_drive.scoring.tracking import (
    HEADING,
    SPEED,
    track,
)

if TYPE_CHECKING:
    from rtw_drive.scoring.cache import SceneCache


_DRIVABLE, _INTERSECTION, _SAME_DIRECTION, _NEAR_CENTERLINE = 0, 1, 2, 3


@dataclass
class _Geo:
    """Per-plan-step map flags."""

    off_road: np.ndarray
    in_inter: np.ndarray


def _agent_pairs(batch: _Batch, cidx: np.ndarray, centers: np.ndarray, speeds: np.ndarray, lookahead: float):
    """(plan, agent) pairs whose swept bounds come close enough to matter (broad phase)."""
    reach = EGO_RADIUS + np.max(np.abs(speeds), axis=1) * lookahead
    lo = centers.min(axis=1) - reach[:, None]
    hi = centers.max(axis=1) + reach[:, None]
    b = batch.pad_bounds[cidx]  # (N, A, 4)
    r = batch.pad_radius[cidx]
    near = (lo[:, None, 0] <= b[..., 2] + r) & (hi[:, None, 0] >= b[..., 0] - r)
    near &= (lo[:, None, 1] <= b[..., 3] + r) & (hi[:, None, 1] >= b[..., 1] - r)
    return np.nonzero(near)


@dataclass
class _Pairs:
    """(plan, agent) pairs that survived the broad phase, with their per-step centres gathered."""

    plan: np.ndarray  # (P,)
    scene: np.ndarray  # (P,) index into the batch
    agent: np.ndarray  # (P,) global agent id in the batch's flat agent table
    ex: np.ndarray  # (P, T) ego box centre, float32, relative to the scene's ego pose
    ey: np.ndarray
    ax: np.ndarray  # (P, T) agent centre, same frame
    ay: np.ndarray
    valid: np.ndarray  # (P, T)
    reach2: np.ndarray  # (P, 1) squared sum of circumradii (plus a margin)
    d2: np.ndarray  # (P, T) squared centre distance at the same step


def _gather_pairs(batch: _Batch, cidx: np.ndarray, states: np.ndarray, centers: np.ndarray) -> _Pairs:
    horizon = max(ttc.PROJECTION_STEPS) * DT
    pi, ai = _agent_pairs(batch, cidx, centers, states[..., SPEED], horizon)
    sc = cidx[pi]
    gid = batch.agent_offset[sc] + ai
    rel = (centers - batch.origin[cidx][:, None, :]).astype(np.float32)
    ex, ey = rel[pi, :, 0], rel[pi, :, 1]
    ax, ay = batch.ax[gid], batch.ay[gid]
    dx, dy = ex - ax, ey - ay
    return _Pairs(
        plan=pi,
        scene=sc,
        agent=gid,
        ex=ex,
        ey=ey,
        ax=ax,
        ay=ay,
        valid=batch.valid[gid],
        # the float32 culls keep a 5 cm margin; every candidate is then tested exactly in float64
        reach2=((EGO_RADIUS + batch.radius[gid] + _CULL_MARGIN) ** 2).astype(np.float32)[:, None],
        d2=dx * dx + dy * dy,
    )


_CULL_MARGIN = 0.05


def _contacts(batch: _Batch, pairs: _Pairs, states: np.ndarray, centers: np.ndarray, geo: _Geo) -> np.ndarray:
    """NC per plan."""
    n = states.shape[0]
    if not len(pairs.plan):
        return np.ones(n)
    p, t = np.nonzero(pairs.valid & (pairs.d2 <= pairs.reach2))
    if not len(p):
        return np.ones(n)
    i, s_, a = pairs.plan[p], pairs.scene[p], pairs.agent[p]
    st, g = states[i, t], batch.xyhv[a, t]
    hl, hw = batch.hl[a], batch.hw[a]
    c = centers[i, t]
    hit = obb_intersect(c[:, 0], c[:, 1], st[:, 2], EGO_HALF_LENGTH, EGO_HALF_WIDTH, g[:, 0], g[:, 1], g[:, 2], hl, hw)
    i, s_, a, t, st, g, hl, hw = i[hit], s_[hit], a[hit], t[hit], st[hit], g[hit], hl[hit], hw[hit]
    if not len(i):
        return np.ones(n)
    ch, sh = np.cos(st[:, 2]), np.sin(st[:, 2])
    front = obb_intersect(st[:, 0] + EGO_FRONT * ch, st[:, 1] + EGO_FRONT * sh, st[:, 2], 0.0, EGO_HALF_WIDTH,
                          g[:, 0], g[:, 1], g[:, 2], hl, hw)  # fmt: skip
    rel = relative_angle(st[:, 0], st[:, 1], st[:, 2], g[:, 0], g[:, 1])
    static = batch.static[a]
    cat = collision.classify_contacts(st[:, SPEED], g[:, 3], static, rel, front)
    flag = geo.off_road[i, t].copy()
    need = (cat == collision.LATERAL) & ~flag
    if need.any():
        flag[need] = batch.multi_lane(s_[need], st[need])
    values = collision.contact_values(cat, flag, static)
    keep = collision.before_first_clear(i * (batch.n_agents + 1) + a, t, values == 1.0)
    return collision.no_at_fault_collision(n, i[keep], values[keep])


def _ttc(
    batch: _Batch, pairs: _Pairs, cidx: np.ndarray, states: np.ndarray, centers: np.ndarray, geo: _Geo
) -> tuple[np.ndarray, np.ndarray]:
    """TTC (PDMS, 4 s) and TTC (EPDMS, 1 s window) per plan."""
    n = states.shape[0]
    if not len(pairs.plan):
        return np.ones(n), np.ones(n)
    rows_i, rows_t, rows_rel, rows_a, rows_order = [], [], [], [], []
    # per (pair, step): the ego centre moved k steps along its heading at its speed, against the agent k
    # steps later (shifted views of the gathered (P, T) arrays; only close candidates are gathered)
    speed = states[..., SPEED]
    vel = np.where(speed >= ttc.MOVING_SPEED, speed, np.nan) * DT  # NaN: not moving, never close
    vx64, vy64 = vel * np.cos(states[..., HEADING]), vel * np.sin(states[..., HEADING])
    vx, vy = vx64.astype(np.float32)[pairs.plan], vy64.astype(np.float32)[pairs.plan]
    for k in ttc.PROJECTION_STEPS:
        tt = N_STATES - k
        dx = pairs.ex[:, :tt] + k * vx[:, :tt] - pairs.ax[:, k:]
        dy = pairs.ey[:, :tt] + k * vy[:, :tt] - pairs.ay[:, k:]
        close = (dx * dx + dy * dy <= pairs.reach2) & pairs.valid[:, k:]
        p, t = np.nonzero(close)
        if not len(p):
            continue
        a = pairs.agent[p]
        g = batch.xyhv[a, t + k]
        st = states[pairs.plan[p], t]
        i_ = pairs.plan[p]
        cx = centers[i_, t, 0] + k * vx64[i_, t]
        cy = centers[i_, t, 1] + k * vy64[i_, t]
        hit = obb_intersect(cx, cy, st[:, HEADING], EGO_HALF_LENGTH, EGO_HALF_WIDTH, g[:, 0], g[:, 1], g[:, 2],
                            batch.hl[a], batch.hw[a])  # fmt: skip
        p, t, g, st = p[hit], t[hit], g[hit], st[hit]
        rows_i.append(pairs.plan[p])
        rows_t.append(t)
        rows_rel.append(relative_angle(st[:, 0], st[:, 1], st[:, 2], g[:, 0], g[:, 1]))
        rows_a.append(pairs.agent[p])
        rows_order.append(t * len(ttc.PROJECTION_STEPS) + ttc.PROJECTION_STEPS.index(k))
    if not rows_i:
        return np.ones(n), np.ones(n)
    i, t, rel = np.concatenate(rows_i), np.concatenate(rows_t), np.concatenate(rows_rel)
    a, order = np.concatenate(rows_a), np.concatenate(rows_order)
    cat = ttc.classify_ttc_hits(rel)
    violation = cat == ttc.VIOLATION
    need = cat == ttc.NEEDS_FLAG
    flag = geo.off_road[i, t] | geo.in_inter[i, t]
    lazy = need & ~flag
    if lazy.any():
        flag[lazy] = batch.multi_lane(cidx[i[lazy]], states[i[lazy], t[lazy]])
    violation |= need & flag
    # as NAVSIM: an agent whose projected contact was harmless is ignored from then on
    keep = collision.before_first_clear(i * (batch.n_agents + 1) + a, order, ~violation)
    i, t, violation = i[keep], t[keep], violation[keep]
    window = t <= ttc.EPDMS_WINDOW_STEPS
    return ttc.time_to_collision(n, i, violation), ttc.time_to_collision(n, i[window], violation[window])


def _red_light(batch: _Batch, cidx: np.ndarray, states: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """(N, T) True where the footprint overlaps a red on-route connector."""
    out = np.zeros(centers.shape[:2], dtype=bool)
    for ci, cache in enumerate(batch.caches):
        if not cache.red_polys:
            continue
        rows = np.flatnonzero(cidx == ci)
        if not len(rows):
            continue
        cen = centers[rows]
        for poly, b, red in zip(cache.red_polys, cache.red_bounds, cache.red_steps, strict=True):
            cand = red[None, :] & (cen[..., 0] >= b[0] - EGO_RADIUS) & (cen[..., 0] <= b[2] + EGO_RADIUS)
            cand &= (cen[..., 1] >= b[1] - EGO_RADIUS) & (cen[..., 1] <= b[3] + EGO_RADIUS)
            i, t = np.nonzero(cand)
            if len(i):
                hit = shapely.intersects(poly, shapely.polygons(ego_corners(states[rows[i], t])))
                out[rows[i[hit]], t[hit]] = True
    return out


def _score_batch(batch: _Batch, cidx: np.ndarray, states: np.ndarray, light: bool = False) -> dict[str, np.ndarray]:
    """Raw sub-scores (no EP normalisation) of tracked states (N, 41, 9); ``cidx`` indexes ``batch.caches``."""
    centers = ego_box_centers(states)
    corners = ego_corners(states)
    inside = batch.masks.contains(cidx[:, None, None], corners[..., 0], corners[..., 1], which=_DRIVABLE)
    codes = batch.masks.codes(cidx[:, None], centers[..., 0], centers[..., 1])
    in_inter = batch.masks.contains(cidx[:, None], centers[..., 0], centers[..., 1], which=_INTERSECTION, codes=codes)
    geo = _Geo(off_road=drivable.off_drivable_steps(inside), in_inter=in_inter)
    pairs = _gather_pairs(batch, cidx, states, centers)
    out = {"dac": drivable.drivable_area_compliance(geo.off_road), "nc": _contacts(batch, pairs, states, centers, geo)}
    same = batch.masks.contains(cidx[:, None], centers[..., 0], centers[..., 1], which=_SAME_DIRECTION, codes=codes)
    outside = ~same & ~geo.in_inter
    out["ddc"] = direction.driving_direction_compliance(direction.oncoming_distance(centers, outside))
    out["tlc"] = traffic_light.traffic_light_compliance(_red_light(batch, cidx, states, centers))
    end = shapely.line_locate_point(batch.routes[cidx], shapely.points(centers[:, -1]))
    out["progress"] = np.maximum(end - batch.start_progress[cidx], 0.0)
    if light:
        return out
    out["ttc"], out["ttc_epdms"] = _ttc(batch, pairs, cidx, states, centers, geo)
    out["lk"] = _lane_keeping(batch, cidx, centers, codes, geo)
    return out


def _lane_keeping(batch: _Batch, cidx: np.ndarray, centers: np.ndarray, codes: np.ndarray, geo: _Geo) -> np.ndarray:
    """LK per plan. The raster codes of the centres answer most points; the rest take the exact segment test."""
    lab = (codes // 3**_NEAR_CENTERLINE) % 3
    near = lab == MASK_IN
    slow = np.nonzero(lab == MASK_MIXED)
    if len(slow[0]):
        # few points: one query per scene that has any (no per-call bank of all scenes' segment indices)
        scene = cidx[slow[0]]
        xs, ys = centers[(*slow, 0)], centers[(*slow, 1)]
        res = np.zeros(len(scene), dtype=bool)
        order = np.argsort(scene, kind="stable")
        for grp in np.split(order, np.flatnonzero(np.diff(scene[order])) + 1):
            res[grp] = batch.caches[scene[grp[0]]].near_centerline.contains(xs[grp], ys[grp])
        near[slow] = res
    return lane_keeping.lane_keeping(~near, geo.in_inter)


def _score_group(cache: SceneCache, states: np.ndarray, light: bool = False) -> dict[str, np.ndarray]:
    """Raw sub-scores of one scene's tracked states."""
    return _score_batch(_Batch([cache]), np.zeros(len(states), dtype=np.int64), states, light)


def _open_loop_collisions(batch: _Batch, cidx: np.ndarray, plans_ego: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(N, 8) raw-plan footprint overlaps an agent box at the waypoint time (plans in their ego frames)."""
    n = len(plans_ego)
    out = np.zeros((n, N_PLAN), dtype=bool)
    if n == 0:
        return out
    steps = np.arange(1, N_PLAN + 1) * PLAN_STEP
    world = _to_world(poses[:, None, :], plans_ego)
    c = ego_box_centers(world)  # (N, 8, 2)
    pi, ai = _agent_pairs(batch, cidx, c, np.zeros((n, 1)), 0.0)
    if not len(pi):
        return out
    sc = cidx[pi]
    gid = batch.agent_offset[sc] + ai
    ag = batch.xyhv[gid][:, steps]  # (P, 8, 4)
    reach = EGO_RADIUS + batch.radius[gid][:, None]
    cp = c[pi]
    close = batch.valid[gid][:, steps] & ((cp[..., 0] - ag[..., 0]) ** 2 + (cp[..., 1] - ag[..., 1]) ** 2 <= reach**2)
    p, k = np.nonzero(close)
    if not len(p):
        return out
    g = ag[p, k]
    hit = obb_intersect(cp[p, k, 0], cp[p, k, 1], world[pi[p], k, 2], EGO_HALF_LENGTH, EGO_HALF_WIDTH, g[:, 0], g[:, 1],
                        g[:, 2], batch.hl[gid[p]], batch.hw[gid[p]])  # fmt: skip
    out[pi[p[hit]], k[hit]] = True
    return out


def _extended_comfort(batch, cidx, sig, previous_plans) -> tuple[np.ndarray, np.ndarray]:
    n = len(cidx)
    ec = np.ones(n)
    available = np.zeros(n)
    if previous_plans is None or n == 0:
        return ec, available
    prev = np.asarray(previous_plans, dtype=np.float64)
    if prev.shape != (n, N_PLAN, 3):
        raise ValueError(f"previous_plans must have shape ({n}, {N_PLAN}, 3) like plans, got {prev.shape}")
    ok = np.isfinite(prev).all(axis=(1, 2))
    if not ok.any():
        return ec, available
    rows = np.flatnonzero(ok)
    ps = batch.take("prev_state", cidx)[rows]
    world = _to_world(ps[:, None, :3], prev[rows])
    states = track(world, ps[:, :3], ps[:, 3], ps[:, 4], ps[:, 5])
    psig = comfort.comfort_signals(*_comfort_inputs(states))
    cur = {k: v[rows] for k, v in sig.items()}
    ec[rows] = extended_comfort.extended_comfort(cur, psig)
    available[rows] = 1.0
    return ec, available


def _open_loop_into(out, batch, caches, cidx, plans, poses) -> None:
    human_plans = batch.take("human_plan", cidx)
    out["endpoint_l1"] = endpoint.endpoint_l1(plans, human_plans)
    collide = _open_loop_collisions(batch, cidx, plans, poses)
    human_collide = batch.take("human_ol_collide", cidx)
    for conv in CONVENTIONS:
        l2 = open_loop.l2_errors(plans[..., :2], human_plans[..., :2], conv)
        col = open_loop.collision_rates(collide, ~human_collide, conv)
        for k, v in {**l2, **col}.items():
            out[f"{k}_{conv}"] = v
            if conv == "uniad":
                out[k] = v
