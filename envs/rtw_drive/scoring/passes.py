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
from rtw_drive.scoring.aggregation import CONVENTIONS
from rtw_drive.scoring.arc_length import locate_on_line
from rtw_drive.scoring.batch import (
    DRIVABLE,
    DT,
    INTERSECTION,
    NEAR_ROUTE,
    ON_ROUTE,
    PAIR_WINDOW_STARTS,
    PAIR_WINDOW_WIDTH,
    Batch,
    to_world,
)
from rtw_drive.scoring.geometry import (
    EGO_HALF_LENGTH,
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


def _agent_pairs(batch: Batch, cidx: np.ndarray, centers: np.ndarray, speeds: np.ndarray, lookahead: float):
    """(plan, agent) pairs whose swept bounds come close enough to matter (broad phase): plan rows and global agent
    ids, in plan order then agent order."""
    reach = EGO_RADIUS + np.abs(speeds).max(axis=1) * lookahead
    # per coordinate: a reduction over the middle axis of (N, T, 2) runs several times slower
    cx, cy = centers[..., 0], centers[..., 1]
    lo = np.stack([cx.min(axis=1), cy.min(axis=1)], axis=-1) - reach[:, None]
    hi = np.stack([cx.max(axis=1), cy.max(axis=1)], axis=-1) + reach[:, None]
    pi, gid = batch.agents_of(cidx)
    b = batch.bounds[gid]  # (P, 4)
    r = batch.radius[gid]
    lo, hi = lo[pi], hi[pi]
    near = (lo[:, 0] <= b[:, 2] + r) & (hi[:, 0] >= b[:, 0] - r)
    near &= (lo[:, 1] <= b[:, 3] + r) & (hi[:, 1] >= b[:, 1] - r)
    return pi[near], gid[near]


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


def _near_in_windows(batch: Batch, states: np.ndarray, centers: np.ndarray, trig: tuple[np.ndarray, np.ndarray],
                     pi: np.ndarray, gid: np.ndarray) -> np.ndarray:  # fmt: skip
    """Which (plan, agent) pairs come close in some time window of :data:`~rtw_drive.scoring.batch.PAIR_WINDOW_STARTS`:
    the box of the plan's centres in the window and of their TTC projections (0 ... 0.9 s ahead along the heading)
    against the box of the agent's centres from the window's first step to 9 steps past its last, with the sum of
    the radii and more than the float32 culls' margin. A pair that fails it has no candidate in NC's or TTC's culls."""
    if not len(pi):
        return np.zeros(0, dtype=bool)
    cos_h, sin_h = trig
    speed = np.abs(states[..., SPEED])
    reach = np.where(speed >= ttc.MOVING_SPEED, speed, 0.0) * (DT * max(ttc.PROJECTION_STEPS))
    near = None
    for axis, (trig_a, lo_b, hi_b) in enumerate(((cos_h, 0, 2), (sin_h, 1, 3))):
        ahead = reach * trig_a
        c = centers[..., axis]
        lo = _window_reduce(np.minimum, c + np.minimum(ahead, 0.0))[pi]  # (P, W)
        hi = _window_reduce(np.maximum, c + np.maximum(ahead, 0.0))[pi]
        r = (batch.radius[gid] + (EGO_RADIUS + _CULL_MARGIN + _WINDOW_SLACK))[:, None]
        lo -= r
        hi += r
        ok = (lo <= batch.window_bounds[hi_b][gid]) & (hi >= batch.window_bounds[lo_b][gid])
        near = ok if near is None else near & ok
    return near.any(axis=1)


def _window_reduce(fn: np.ufunc, a: np.ndarray) -> np.ndarray:
    """``fn`` (minimum or maximum) of (N, T) values over each window of
    :data:`~rtw_drive.scoring.batch.PAIR_WINDOW_STARTS` (equal widths, the last window to the end): (N, W), as
    strided pairwise operations (faster than ``reduceat`` or a reduction over a short axis)."""
    width, n_w = PAIR_WINDOW_WIDTH, len(PAIR_WINDOW_STARTS)
    stop = width * n_w
    out = fn(a[:, 0:stop:width], a[:, 1:stop:width])
    for j in range(2, width):
        fn(out, a[:, j:stop:width], out=out)
    for t in range(stop, a.shape[1]):
        fn(out[:, -1], a[:, t], out=out[:, -1])
    return out


#: Added to the culls' margin in the window test: far more than the float32 rounding of the culls' distances.
_WINDOW_SLACK = 0.01


def _gather_pairs(batch: Batch, cidx: np.ndarray, states: np.ndarray, centers: np.ndarray,
                  trig: tuple[np.ndarray, np.ndarray] | None = None) -> _Pairs:  # fmt: skip
    horizon = max(ttc.PROJECTION_STEPS) * DT
    pi, gid = _agent_pairs(batch, cidx, centers, states[..., SPEED], horizon)
    if trig is not None:  # the finer broad phase, per time window
        keep = _near_in_windows(batch, states, centers, trig, pi, gid)
        pi, gid = pi[keep], gid[keep]
    sc = cidx[pi]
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


def _overlaps(batch: Batch, pairs: _Pairs, states: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pair, step) of every overlap of the ego footprint and an agent box at the same step (touching included):
    NC's contacts, and TTC's hits of the 0 s projection."""
    if not len(pairs.plan):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    p, t = np.nonzero(pairs.valid & (pairs.d2 <= pairs.reach2))
    i, a = pairs.plan[p], pairs.agent[p]
    st, g, c = states[i, t], batch.xyhv[a, t], centers[i, t]
    hit = obb_intersect(c[:, 0], c[:, 1], st[:, 2], EGO_HALF_LENGTH, EGO_HALF_WIDTH, g[:, 0], g[:, 1], g[:, 2],
                        batch.hl[a], batch.hw[a])  # fmt: skip
    return p[hit], t[hit]


def _contacts(
    batch: Batch, pairs: _Pairs, states: np.ndarray, geo: _Geo, overlaps: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """NC per plan: (PDMS: every agent, EPDMS: without the agents touching the ego at t = 0)."""
    n = states.shape[0]
    p, t = overlaps
    if not len(p):
        return np.ones(n), np.ones(n)
    i, s_, a = pairs.plan[p], pairs.scene[p], pairs.agent[p]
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


def _ttc(
    batch: Batch,
    pairs: _Pairs,
    cidx: np.ndarray,
    states: np.ndarray,
    centers: np.ndarray,
    geo: _Geo,
    overlaps: tuple[np.ndarray, np.ndarray],
    trig: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """TTC per plan: (PDMS: steps 0 ... 4.0 s, every agent; EPDMS: steps 0 ... 3.1 s, without the agents touching
    the ego at t = 0); ``trig``: the (N, T) cosine and sine of the headings, if already computed."""
    n = states.shape[0]
    if not len(pairs.plan):
        return np.ones(n), np.ones(n)
    rows_i, rows_t, rows_rel, rows_a, rows_order = [], [], [], [], []
    # per (pair, step): the ego centre moved k steps along its heading at |speed|, against the agent k steps
    # later (shifted views of the gathered (P, T) arrays; only close candidates are gathered)
    speed = np.abs(states[..., SPEED])
    vel = np.where(speed >= ttc.MOVING_SPEED, speed, np.nan) * DT  # NaN: not moving, never close
    cos_h, sin_h = (np.cos(states[..., HEADING]), np.sin(states[..., HEADING])) if trig is None else trig
    vx64, vy64 = vel * cos_h, vel * sin_h
    vx, vy = vx64.astype(np.float32)[pairs.plan], vy64.astype(np.float32)[pairs.plan]
    for j, k in enumerate(ttc.PROJECTION_STEPS):
        if k == 0:  # the unmoved footprint: NC's overlaps, at the steps where the ego moves
            p, t = overlaps
            keep = np.isfinite(vel[pairs.plan[p], t])
            p, t = p[keep], t[keep]
            g, st = batch.xyhv[pairs.agent[p], t], states[pairs.plan[p], t]
        else:
            tt = N_STATES - k
            dx = pairs.ex[:, :tt] + k * vx[:, :tt] - pairs.ax[:, k:]
            dy = pairs.ey[:, :tt] + k * vy[:, :tt] - pairs.ay[:, k:]
            p, t = np.nonzero((dx * dx + dy * dy <= pairs.reach2) & pairs.valid[:, k:])
            a = pairs.agent[p]
            g = batch.xyhv[a, t + k]
            i_ = pairs.plan[p]
            st = states[i_, t]
            cx = centers[i_, t, 0] + k * vx64[i_, t]
            cy = centers[i_, t, 1] + k * vy64[i_, t]
            hit = obb_intersect(cx, cy, st[:, HEADING], EGO_HALF_LENGTH, EGO_HALF_WIDTH, g[:, 0], g[:, 1], g[:, 2],
                                batch.hl[a], batch.hw[a])  # fmt: skip
            p, t, g, st = p[hit], t[hit], g[hit], st[hit]
        if not len(p):
            continue
        rows_i.append(pairs.plan[p])
        rows_t.append(t)
        rows_rel.append(relative_angle(st[:, 0], st[:, 1], st[:, 2], g[:, 0], g[:, 1]))
        rows_a.append(pairs.agent[p])
        rows_order.append(t * len(ttc.PROJECTION_STEPS) + j)
    if not rows_i:
        return np.ones(n), np.ones(n)
    i, t, rel = np.concatenate(rows_i), np.concatenate(rows_t), np.concatenate(rows_rel)
    a, order = np.concatenate(rows_a), np.concatenate(rows_order)
    cat = ttc.classify_ttc_hits(rel)
    violation = cat == ttc.VIOLATION
    need = cat == ttc.NEEDS_FLAG
    flag = geo.off_road[i, t].copy()
    lazy = need & ~flag
    if lazy.any():
        # rear axle strictly inside an intersection polygon (lane connectors do not count), or several lanes
        st = states[i[lazy], t[lazy]]
        sc = cidx[i[lazy]]
        f = batch.masks.contains(sc, st[:, 0], st[:, 1], which=INTERSECTION)
        if not f.all():
            f[~f] = batch.multi_lane(sc[~f], st[~f])
        flag[lazy] = f
    violation |= need & flag
    # as NAVSIM: an agent whose projected contact was harmless is ignored from then on (per plan and agent, so
    # dropping the agents touching the ego at t = 0 and the steps after 3.1 s changes nothing for the rest)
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
    pairs = _gather_pairs(batch, cidx, states, centers, (cos_h, sin_h))
    out = {"dac": drivable.drivable_area_compliance(geo.off_road)}
    overlaps = _overlaps(batch, pairs, states, centers)
    out["nc"], out["nc_epdms"] = _contacts(batch, pairs, states, geo, overlaps)
    on_route = batch.masks.contains(cidx[:, None], centers[..., 0], centers[..., 1], which=ON_ROUTE, codes=codes)
    steps = direction.step_lengths(centers)
    out["ddc"] = direction.driving_direction_compliance(
        direction.oncoming_distance(centers, ~on_route & ~in_inter, steps=steps)
    )
    out["ddc_v1_1"] = direction.driving_direction_compliance(direction.oncoming_distance(centers, ~on_route, steps=steps))
    out["tlc"] = traffic_light.traffic_light_compliance(_red_light(batch, cidx, states, centers))
    end = locate_on_line(batch.routes[cidx], centers[:, -1])
    out["progress"] = np.maximum(end - batch.start_progress[cidx], 0.0)
    out["ttc"], out["ttc_epdms"] = _ttc(batch, pairs, cidx, states, centers, geo, overlaps, (cos_h, sin_h))
    out["lk"] = _lane_keeping(batch, cidx, centers, codes, geo)
    out["comfort"], out["comfort_v2"] = _comfort(states)
    return out


#: Steps at which LK first tests every plan exactly (any 20 consecutive steps hold two of them).
_LK_PROBES = np.arange(0, N_STATES, 10)


def _lane_keeping(batch: Batch, cidx: np.ndarray, centers: np.ndarray, codes: np.ndarray, geo: _Geo) -> np.ndarray:
    """LK per plan. The raster codes answer the centres far from the route centreline; the 1 m band around it is
    all boundary cells, whose centres take the exact segment test. A plan whose centre is near the line and
    outside intersections at every 10th step cannot stay far for 20 counted steps (LK = 1) and is not tested
    further. For the others LK is bounded first with the untested steps counted as far (LK = 1 means 1 for
    sure) and as near (LK = 0 means 0 for sure, LK being monotone in the far steps); only the plans the two
    bounds leave open are tested at every step."""
    lab = code_digit(codes, NEAR_ROUTE)
    near = lab == MASK_IN
    mixed = lab == MASK_MIXED

    def exact(rows: np.ndarray, cols: np.ndarray) -> None:
        if len(rows):
            near[rows, cols] = batch.near_route.contains(cidx[rows], centers[rows, cols, 0], centers[rows, cols, 1])

    probe = np.zeros_like(mixed)
    probe[:, _LK_PROBES] = True
    exact(*np.nonzero(mixed & probe))
    undecided = np.flatnonzero(~np.all((near & ~geo.in_inter)[:, _LK_PROBES], axis=1))
    out = np.ones(len(near))
    if not len(undecided):
        return out
    inter = geo.in_inter[undecided]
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
        out[rows] = lane_keeping.lane_keeping(~near[rows], geo.in_inter[rows])
    return out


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
    n = len(plans_ego)
    out = np.zeros((n, N_PLAN), dtype=bool)
    if n == 0:
        return out
    steps = np.arange(1, N_PLAN + 1) * PLAN_STEP
    world = to_world(poses[:, None, :], plans_ego)
    c = ego_box_centers(world)  # (N, 8, 2)
    pi, gid = _agent_pairs(batch, cidx, c, np.zeros((n, 1)), 0.0)
    if not len(pi):
        return out
    ag = batch.xyhv[gid[:, None], steps]  # (P, 8, 4), only the waypoint steps gathered
    reach = EGO_RADIUS + batch.radius[gid][:, None]
    cp = c[pi]
    close = batch.valid[gid[:, None], steps] & ((cp[..., 0] - ag[..., 0]) ** 2 + (cp[..., 1] - ag[..., 1]) ** 2 <= reach**2)
    p, k = np.nonzero(close)
    if not len(p):
        return out
    g = ag[p, k]
    hit = obb_intersect(cp[p, k, 0], cp[p, k, 1], world[pi[p], k, 2], EGO_HALF_LENGTH, EGO_HALF_WIDTH, g[:, 0], g[:, 1],
                        g[:, 2], batch.hl[gid[p]], batch.hw[gid[p]])  # fmt: skip
    out[pi[p[hit]], k[hit]] = True
    return out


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
