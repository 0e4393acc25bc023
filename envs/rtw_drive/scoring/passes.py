"""The sub-score passes over tracked states, all plans of all scenes at once: the map flags (DAC, DDC, LK,
intersections), agent contacts (NC) and projected contacts (TTC), red lights (TLC), lane keeping (LK),
progress, comfort (C, C2, HC), extended comfort (EC) and the open-loop keys on the raw plans.

Every pass computes NAVSIM v1.1's (PDMS) and v2's (EPDMS) variant from one set of contacts: they differ only
in which agents take part (v2 drops those whose box touches the ego footprint at t = 0) and in TTC's last
tested step (4.0 s and 3.1 s).

:func:`score_batch` scores tracked states against a :class:`~rtw_drive.scoring.batch.Batch` (built by
:mod:`~rtw_drive.scoring.batch`; this module never builds one from scenes, only from a cache it is handed);
:func:`score_tracked` is the entry point for tracked states of one scene (or of a modified copy of its cache,
:func:`rtw_drive.scoring.cache.cache_with_agents`), as the cache's reference and human scores and PDM-Closed's
selection use it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely

from rtw_drive.scenes.scene import N_PLAN, N_STATES, PLAN_STEP
from rtw_drive.scenes.vehicle import EGO_FRONT
from rtw_drive.scoring import kernels
from rtw_drive.scoring.aggregation import CONVENTIONS
from rtw_drive.scoring.arc_length import locate_on_line
from rtw_drive.scoring.batch import DRIVABLE, INTERSECTION, NEAR_ROUTE, ON_ROUTE, Batch, to_world
from rtw_drive.scoring.contacts import Hits, find_hits, waypoint_overlaps
from rtw_drive.scoring.geometry import (
    CODE_DIGITS,
    EGO_HALF_WIDTH,
    EGO_RADIUS,
    MASK_IN,
    MASK_MIXED,
    code_digit,
    ego_box,
    ego_box_centers,
    ego_corners,
    obb_intersect,
    relative_angle,
    segment_point,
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
from rtw_drive.scoring.tracking import ACCEL, HEADING, SPEED, YAW_ACCEL, YAW_RATE, track

if TYPE_CHECKING:
    from rtw_drive.scoring.cache import SceneCache

#: Raw keys of :func:`score_batch`.
RAW_KEYS = ("nc", "nc_epdms", "dac", "ddc", "ddc_v1_1", "tlc", "ttc", "ttc_epdms", "lk", "progress", "comfort", "comfort_v2")


@dataclass
class _Geo:
    """Per-plan-step map flags."""

    off_road: np.ndarray  # (N, T) a footprint corner strictly inside no drivable polygon
    in_inter: np.ndarray  # (N, T) box centre strictly inside an intersection polygon


def _contacts(batch: Batch, cidx: np.ndarray, hits: Hits, states: np.ndarray, geo: _Geo) -> tuple[np.ndarray, np.ndarray]:
    """NC per plan: (PDMS: every agent, EPDMS: without the agents touching the ego at t = 0)."""
    n = states.shape[0]
    i, a, t = hits.plan, hits.agent, hits.step
    if not len(i):
        return np.ones(n), np.ones(n)
    s_ = cidx[i]
    st, g = states[i, t], batch.xyhv[a, t]
    hl, hw = batch.hl[a], batch.hw[a]
    ch, sh = np.cos(st[:, 2]), np.sin(st[:, 2])
    front = obb_intersect(st[:, 0] + EGO_FRONT * ch, st[:, 1] + EGO_FRONT * sh, st[:, 2], 0.0, EGO_HALF_WIDTH,
                          g[:, 0], g[:, 1], g[:, 2], hl, hw)  # fmt: skip
    rel = relative_angle(st[:, 0], st[:, 1], st[:, 2], g[:, 0], g[:, 1])
    cat = collision.classify_contacts(st[:, SPEED], batch.first_speed[a], batch.static[a], rel, front)
    flag = geo.off_road[i, t].copy()
    need = (cat == collision.LATERAL) & ~flag
    if need.any():
        flag[need] = batch.multi_lane(s_[need], st[need])
    values = collision.contact_values(cat, flag, batch.static[a])
    # the ignore rule is per (plan, agent): dropping other agents changes nothing for the ones kept
    keep = collision.before_first_clear(i * (batch.n_agents + 1) + a, t, values == 1.0)
    nc = collision.no_at_fault_collision(n, i[keep], values[keep])
    keep_e = keep & ~batch.contact_t0[a]
    return nc, collision.no_at_fault_collision(n, i[keep_e], values[keep_e])


def _ttc(batch: Batch, cidx: np.ndarray, hits: Hits, states: np.ndarray, geo: _Geo) -> tuple[np.ndarray, np.ndarray]:
    """TTC per plan: (PDMS: steps 0 ... 4.0 s, every agent; EPDMS: steps 0 ... 3.1 s, without the agents touching
    the ego at t = 0). The 0 s projection's hits are NC's overlaps at the steps where the ego moves."""
    n = states.shape[0]
    moving = np.abs(states[hits.plan, hits.step, SPEED]) >= ttc.MOVING_SPEED
    i = np.concatenate([hits.plan[moving], hits.ttc_plan])
    if not len(i):
        return np.ones(n), np.ones(n)
    t = np.concatenate([hits.step[moving], hits.ttc_step])
    a = np.concatenate([hits.agent[moving], hits.ttc_agent])
    j = np.concatenate([np.zeros(int(moving.sum()), dtype=np.int64), hits.ttc_projection])
    k = np.asarray(ttc.PROJECTION_STEPS)[j]
    st, g = states[i, t], batch.xyhv[a, t + k]
    rel = relative_angle(st[:, 0], st[:, 1], st[:, 2], g[:, 0], g[:, 1])
    cat = ttc.classify_ttc_hits(rel)
    violation = cat == ttc.VIOLATION
    need = cat == ttc.NEEDS_FLAG
    flag = geo.off_road[i, t].copy()
    lazy = need & ~flag
    if lazy.any():
        # rear axle strictly inside an intersection polygon (lane connectors do not count), or several lanes
        st = st[lazy]
        sc = cidx[i[lazy]]
        f = batch.masks.contains(sc, st[:, 0], st[:, 1], which=INTERSECTION)
        if not f.all():
            f[~f] = batch.multi_lane(sc[~f], st[~f])
        flag[lazy] = f
    violation |= need & flag
    # as NAVSIM: an agent whose projected contact was harmless is ignored from then on (steps in time order, then
    # the projections; per plan and agent, so dropping the agents touching the ego at t = 0 and the steps after
    # 3.1 s changes nothing for the rest)
    order = t * len(ttc.PROJECTION_STEPS) + j
    keep = collision.before_first_clear(i * (batch.n_agents + 1) + a, order, ~violation)
    keep_e = keep & (t <= ttc.EPDMS_LAST_STEP) & ~batch.contact_t0[a]
    return ttc.time_to_collision(n, i[keep], violation[keep]), ttc.time_to_collision(n, i[keep_e], violation[keep_e])


def _red_light(batch: Batch, cidx: np.ndarray, states: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """(N, T) True where the footprint overlaps a red on-route connector (all scenes' connectors in one test)."""
    out = np.zeros(centers.shape[:2], dtype=bool)
    polys, bounds, steps, offset, count = batch.red_table()
    if not len(polys):
        return out
    cnt = count[cidx]
    plan = np.repeat(np.arange(len(cidx)), cnt)
    if not len(plan):
        return out
    red = offset[cidx][plan] + np.arange(len(plan)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    b = bounds[red]
    cen = centers[plan]  # (P, T, 2)
    cand = steps[red] & (cen[..., 0] >= b[:, None, 0] - EGO_RADIUS) & (cen[..., 0] <= b[:, None, 2] + EGO_RADIUS)
    cand &= (cen[..., 1] >= b[:, None, 1] - EGO_RADIUS) & (cen[..., 1] <= b[:, None, 3] + EGO_RADIUS)
    p, t = np.nonzero(cand)
    if len(p):
        i = plan[p]
        hit = shapely.intersects(polys[red[p]], shapely.polygons(ego_corners(states[i, t])))
        out[i[hit], t[hit]] = True
    return out


def score_batch(batch: Batch, cidx: np.ndarray, states: np.ndarray) -> dict[str, np.ndarray]:
    """Raw sub-scores (:data:`RAW_KEYS`, no EP) of tracked states (N, 41, 9); ``cidx`` indexes ``batch.caches``."""
    centers, corners, cos_h, sin_h = ego_box(states)
    inside = batch.masks.contains(cidx[:, None, None], corners[..., 0], corners[..., 1], which=DRIVABLE)
    codes = batch.masks.codes(cidx[:, None], centers[..., 0], centers[..., 1])
    in_inter = batch.masks.contains(cidx[:, None], centers[..., 0], centers[..., 1], which=INTERSECTION, codes=codes)
    geo = _Geo(off_road=drivable.off_drivable_steps(inside), in_inter=in_inter)
    hits = find_hits(batch, cidx, states, centers, (cos_h, sin_h))
    out = {"dac": drivable.drivable_area_compliance(geo.off_road)}
    out["nc"], out["nc_epdms"] = _contacts(batch, cidx, hits, states, geo)
    on_route = batch.masks.contains(cidx[:, None], centers[..., 0], centers[..., 1], which=ON_ROUTE, codes=codes)
    steps = direction.step_lengths(centers)
    out["ddc"] = direction.driving_direction_compliance(
        direction.oncoming_distance(centers, ~on_route & ~in_inter, steps=steps)
    )
    out["ddc_v1_1"] = direction.driving_direction_compliance(direction.oncoming_distance(centers, ~on_route, steps=steps))
    out["tlc"] = traffic_light.traffic_light_compliance(_red_light(batch, cidx, states, centers))
    end = locate_on_line(batch.routes[cidx], centers[:, -1])
    out["progress"] = np.maximum(end - batch.start_progress[cidx], 0.0)
    out["ttc"], out["ttc_epdms"] = _ttc(batch, cidx, hits, states, geo)
    out["lk"] = _lane_keeping(batch, cidx, centers, codes, geo)
    out["comfort"], out["comfort_v2"] = _comfort(states)
    return out


#: Steps at which LK first tests every plan exactly (any 20 consecutive steps hold two of them).
_LK_PROBE_STEP = 10
_LK_PROBES = np.arange(0, N_STATES, _LK_PROBE_STEP)


def _lane_keeping(batch: Batch, cidx: np.ndarray, centers: np.ndarray, codes: np.ndarray, geo: _Geo) -> np.ndarray:
    """LK per plan. The raster codes answer the centres far from the route centreline; the 1 m band around it is
    all boundary cells, whose centres take the exact segment test. Compiled: plan by plan, step by step
    (:func:`_lane_keeping_kernel`); numpy: :func:`_lane_keeping_numpy`."""
    if kernels.backend() == "numba":
        out = np.empty(len(cidx))
        _lane_keeping_kernel(cidx.astype(np.int64), np.ascontiguousarray(centers[..., 0]),
                             np.ascontiguousarray(centers[..., 1]), np.ascontiguousarray(codes), CODE_DIGITS[NEAR_ROUTE],
                             geo.in_inter, batch.near_route.tables(), lane_keeping.MAX_STEPS, out)  # fmt: skip
        rows = np.flatnonzero(out < 0)  # a centre outside its scene's grid: the numpy path, shapely included
        if len(rows):
            out[rows] = _lane_keeping_numpy(batch, cidx[rows], centers[rows], codes[rows], geo.in_inter[rows])
        return out
    return _lane_keeping_numpy(batch, cidx, centers, codes, geo.in_inter)


def _lane_keeping_numpy(batch: Batch, cidx: np.ndarray, centers: np.ndarray, codes: np.ndarray,
                        in_inter: np.ndarray) -> np.ndarray:  # fmt: skip
    """LK with the exact tests batched: a plan whose centre is near the line and outside intersections at every 10th
    step cannot stay far for 20 counted steps (LK = 1) and is not tested further. For the others LK is bounded first
    with the untested steps counted as far (LK = 1 means 1 for sure) and as near (LK = 0 means 0 for sure, LK being
    monotone in the far steps); only the plans the two bounds leave open are tested at every step."""
    lab = code_digit(codes, NEAR_ROUTE)
    near = lab == MASK_IN
    mixed = lab == MASK_MIXED

    def exact(rows: np.ndarray, cols: np.ndarray) -> None:
        if len(rows):
            near[rows, cols] = batch.near_route.contains(cidx[rows], centers[rows, cols, 0], centers[rows, cols, 1])

    probe = np.zeros_like(mixed)
    probe[:, _LK_PROBES] = True
    exact(*np.nonzero(mixed & probe))
    undecided = np.flatnonzero(~np.all((near & ~in_inter)[:, _LK_PROBES], axis=1))
    out = np.ones(len(near))
    if not len(undecided):
        return out
    inter = in_inter[undecided]
    unknown = mixed[undecided] & ~probe[undecided]
    far_at_most = ~near[undecided]  # the untested steps counted far
    low = lane_keeping.lane_keeping(far_at_most, inter)
    high = lane_keeping.lane_keeping(far_at_most & ~unknown, inter)  # and counted near
    out[undecided] = low
    open_ = (low == 0.0) & (high == 1.0)
    if open_.any():
        rows = undecided[open_]
        r, c = np.nonzero(mixed[rows] & ~probe[rows])
        exact(rows[r], c)
        out[rows] = lane_keeping.lane_keeping(~near[rows], in_inter[rows])
    return out


@kernels.jit
def _lane_keeping_kernel(rows, cx, cy, codes, digit, in_inter, tables, max_steps, out):  # pragma: no cover - compiled
    """LK plan by plan, :func:`~rtw_drive.scoring.metrics.lane_keeping.lane_keeping`'s counter step by step: a
    centre's raster digit decides near or far, a mixed cell's centre takes the exact segment test, and a plan stops
    at its first 20 far counted steps. The probes first, as :func:`_lane_keeping_numpy` (a plan near the line and
    outside intersections at every 10th step has LK = 1). -1 where a centre outside its scene's grid needs shapely."""
    n, n_t = cx.shape
    for i in range(n):
        s = rows[i]
        lk = 1.0
        decided = True
        for t in range(0, n_t, _LK_PROBE_STEP):
            near = _near_route(s, cx[i, t], cy[i, t], codes[i, t], digit, tables)
            if near < 0:
                lk = -1.0
                break
            if near == 0 or in_inter[i, t]:
                decided = False
                break
        if decided:
            out[i] = lk
            continue
        count = 0
        for t in range(n_t):
            if in_inter[i, t]:
                continue
            near = _near_route(s, cx[i, t], cy[i, t], codes[i, t], digit, tables)
            if near < 0:
                lk = -1.0
                break
            count = 0 if near == 1 else count + 1
            if count >= max_steps:
                lk = 0.0
                break
        out[i] = lk


@kernels.jit
def _near_route(s, x, y, code, digit, tables):  # pragma: no cover - compiled
    """1 if the centre is within 0.5 m of the route centreline, 0 if not, -1 if shapely must say (outside the grid)."""
    lab = digit[code]
    if lab == MASK_MIXED:
        return segment_point(s, x, y, tables)
    return 1 if lab == MASK_IN else 0


def _comfort(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """C (NAVSIM v1.1) and C2 (v2 / nuPlan, no history) per plan."""
    c1, c2 = comfort.comfort_both(states[..., ACCEL], states[..., HEADING], states[..., YAW_RATE], states[..., YAW_ACCEL])
    return c1.astype(np.float64), c2.astype(np.float64)


def history_comfort_pass(batch: Batch, cidx: np.ndarray, states: np.ndarray) -> np.ndarray:
    """HC per plan: C2 on the scene's 14 past states followed by the 41 tracked ones."""
    return comfort.history_comfort(
        batch.take("past_lon", cidx),
        batch.take("past_heading", cidx),
        states[..., ACCEL],
        states[..., HEADING],
        states[..., YAW_RATE],
        states[..., YAW_ACCEL],
    )


def score_tracked(cache: SceneCache, states: np.ndarray, history: bool = True) -> dict[str, np.ndarray]:
    """The sub-scores (all but EP and EC) of tracked states of one scene, each (N,).

    :param cache: the scene's cache (:func:`rtw_drive.scoring.cache.get_cache`), or a modified copy of it (such
        as :func:`rtw_drive.scoring.cache.cache_with_agents` with forecast agents)
    :param states: (N, 41, 9) states in the layout of :mod:`rtw_drive.scoring.tracking`
    :param history: compute HC on the scene's past (else HC = 1, as for a trajectory scored without history)
    :return: :data:`RAW_KEYS` (``nc``, ``ttc``: PDMS / v1.1; ``nc_epdms``, ``ttc_epdms``: EPDMS / v2; ``ddc``: v2
        rule, ``ddc_v1_1``: v1.1's reported one; ``comfort``: C, ``comfort_v2``: C2; ``progress`` in m) and ``hc``
    """
    states = np.asarray(states, dtype=np.float64)
    batch = Batch([cache])
    cidx = np.zeros(len(states), dtype=np.int64)
    out = score_batch(batch, cidx, states)
    out["hc"] = history_comfort_pass(batch, cidx, states) if history else np.ones(len(states))
    return out


def open_loop_collisions(batch: Batch, cidx: np.ndarray, plans_ego: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(N, 8) raw-plan footprint overlaps an agent box at the waypoint time (plans in their ego frames)."""
    steps = np.arange(1, N_PLAN + 1) * PLAN_STEP
    world = to_world(poses[:, None, :], plans_ego)
    return waypoint_overlaps(batch, cidx, ego_box_centers(world), world[..., 2], steps)


def extended_comfort_pass(
    batch: Batch, cidx: np.ndarray, states: np.ndarray, previous_plans: np.ndarray | None, navsim_compat: bool
) -> tuple[np.ndarray, np.ndarray]:
    """EC and ``ec_available`` per plan; ``previous_plans`` rows with NaN mean "no earlier plan"."""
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
    ps = batch.take_variant("prev_init", cidx[rows], navsim_compat)  # pose (3), speed, accel, yaw rate, steering
    world = to_world(ps[:, None, :3], prev[rows])
    pst = track(world, ps[:, :3], ps[:, 3], ps[:, 4], ps[:, 5], ps[:, 6], navsim_compat=navsim_compat)
    cur = states[rows]
    ec[rows] = extended_comfort.extended_comfort(cur[..., ACCEL], cur[..., HEADING], pst[..., ACCEL], pst[..., HEADING])
    available[rows] = 1.0
    return ec, available


def open_loop_into(out, batch, caches, cidx, plans, poses) -> None:
    human_plans = batch.take("human_plan", cidx)
    out["endpoint_l1"] = endpoint.endpoint_l1(plans, human_plans)
    collide = open_loop_collisions(batch, cidx, plans, poses)
    human_collide = batch.take("human_ol_collide", cidx)
    for conv in CONVENTIONS:
        l2 = open_loop.l2_errors(plans[..., :2], human_plans[..., :2], conv)
        col = open_loop.collision_rates(collide, ~human_collide, conv)
        for k, v in {**l2, **col}.items():
            out[f"{k}_{conv}"] = v
            if conv == "uniad":
                out[k] = v
