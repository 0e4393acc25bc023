"""The ego-agent contact search of NC and TTC: which (plan, agent, step) boxes overlap at the same step (NC's
contacts, TTC's 0 s projection) and along TTC's projections (the footprint moved 0.3, 0.6 and 0.9 s along its
heading, against the agent that many steps later).

Both backends of :mod:`~rtw_drive.scoring.kernels` find the same hits, each one decided by the same float64
separating-axis test (:func:`~rtw_drive.scoring.geometry.obb_intersect`); they differ only in how they skip the
pairs and steps that cannot hit:

- ``numpy``: a broad phase over (plan, agent) pairs (swept bounds, then per time window of
  :data:`~rtw_drive.scoring.batch.PAIR_WINDOW_STARTS`), float32 centre-distance culls with a 5 cm margin on the
  surviving pairs' (pair, step) arrays, the exact test on the candidates;
- ``numba``: the same tests plan by plan, agent by agent and window by window in one compiled loop, the centre
  distance in float64 with the same margin.

Every culling test is conservative (a box overlap implies centres within the sum of the circumradii), so the hits
do not depend on the culls, only on the exact test. The hits' order is not part of the contract: the passes that
read them (:func:`rtw_drive.scoring.passes.score_batch`) reduce them with order-free minima.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtw_drive.scenes.scene import N_STATES
from rtw_drive.scoring import kernels
from rtw_drive.scoring.batch import DT, PAIR_WINDOW_STARTS, PAIR_WINDOW_WIDTH, Batch
from rtw_drive.scoring.geometry import EGO_HALF_LENGTH, EGO_HALF_WIDTH, EGO_RADIUS, OBB_EPS, obb_intersect
from rtw_drive.scoring.metrics import ttc
from rtw_drive.scoring.tracking import SPEED

#: The float32 culls' margin (m): every candidate is then tested exactly in float64.
CULL_MARGIN = 0.05
#: Added to the culls' margin in the window test: far more than the float32 rounding of the culls' distances.
WINDOW_SLACK = 0.01


@dataclass
class Hits:
    """Ego-agent box overlaps of a call's plans (global agent ids of :class:`~rtw_drive.scoring.batch.Batch`)."""

    plan: np.ndarray  # (K,) same-step overlaps: plan row, agent, step
    agent: np.ndarray
    step: np.ndarray
    ttc_plan: np.ndarray  # (M,) TTC's projected overlaps (0.3, 0.6, 0.9 s): plan row, agent, step of the ego,
    ttc_agent: np.ndarray
    ttc_step: np.ndarray
    ttc_projection: np.ndarray  # index into ttc.PROJECTION_STEPS (1, 2 or 3)


def find_hits(batch: Batch, cidx: np.ndarray, states: np.ndarray, centers: np.ndarray,
              trig: tuple[np.ndarray, np.ndarray]) -> Hits:  # fmt: skip
    """Every same-step and projected overlap of the plans' footprints with their scenes' agents.

    :param batch: the call's batch
    :param cidx: (N,) batch row of each plan
    :param states: (N, 41, 9) tracked states
    :param centers: (N, 41, 2) ego box centres (:func:`~rtw_drive.scoring.geometry.ego_box`)
    :param trig: the (N, 41) cosine and sine of the headings
    """
    speed = np.abs(states[..., SPEED])
    # TTC's displacement per step along the heading; NaN where the ego does not move (never projected)
    vel = np.where(speed >= ttc.MOVING_SPEED, speed, np.nan) * DT
    vx, vy = vel * trig[0], vel * trig[1]
    if kernels.backend() == "numba":
        a_cos, a_sin = batch.agent_trig
        same, projected = _hits_kernel(
            cidx.astype(np.int64), batch.agent_offset, batch.agent_count, np.ascontiguousarray(centers[..., 0]),
            np.ascontiguousarray(centers[..., 1]), np.ascontiguousarray(trig[0]), np.ascontiguousarray(trig[1]),
            np.ascontiguousarray(vx), np.ascontiguousarray(vy), speed.max(axis=1), batch.xyhv, a_cos, a_sin,
            batch.valid, batch.hl, batch.hw, batch.radius, batch.bounds, batch.window_bounds,
        )  # fmt: skip
        return Hits(*same.T, *projected.T)
    return _find_hits_numpy(batch, cidx, states, centers, trig, vx, vy)


def waypoint_overlaps(batch: Batch, cidx: np.ndarray, centers: np.ndarray, heading: np.ndarray,
                      steps: np.ndarray) -> np.ndarray:  # fmt: skip
    """(N, K) whether each plan's footprint at its K waypoints overlaps an agent box at the waypoint's step (the
    open-loop collision rate's test).

    :param centers: (N, K, 2) ego box centres at the waypoints
    :param heading: (N, K) their headings
    :param steps: (K,) the agents' step of each waypoint
    """
    n, k = heading.shape
    out = np.zeros((n, k), dtype=bool)
    if n == 0:
        return out
    if kernels.backend() == "numba":
        a_cos, a_sin = batch.agent_trig
        _waypoint_kernel(cidx.astype(np.int64), batch.agent_offset, batch.agent_count,
                         np.ascontiguousarray(centers[..., 0]), np.ascontiguousarray(centers[..., 1]),
                         np.ascontiguousarray(np.cos(heading)), np.ascontiguousarray(np.sin(heading)),
                         np.asarray(steps, dtype=np.int64), batch.xyhv, a_cos, a_sin, batch.valid, batch.hl, batch.hw,
                         batch.radius, batch.bounds, out)  # fmt: skip
        return out
    pi, gid = agent_pairs(batch, cidx, centers, np.zeros((n, 1)), 0.0)
    if not len(pi):
        return out
    ag = batch.xyhv[gid[:, None], steps]  # (P, K, 4), only the waypoint steps gathered
    reach = EGO_RADIUS + batch.radius[gid][:, None]
    cp = centers[pi]
    close = batch.valid[gid[:, None], steps] & ((cp[..., 0] - ag[..., 0]) ** 2 + (cp[..., 1] - ag[..., 1]) ** 2 <= reach**2)
    p, j = np.nonzero(close)
    if not len(p):
        return out
    g = ag[p, j]
    hit = obb_intersect(cp[p, j, 0], cp[p, j, 1], heading[pi[p], j], EGO_HALF_LENGTH, EGO_HALF_WIDTH, g[:, 0], g[:, 1],
                        g[:, 2], batch.hl[gid[p]], batch.hw[gid[p]])  # fmt: skip
    out[pi[p[hit]], j[hit]] = True
    return out


# ------------------------------------------------------------------------------------------------ numpy backend
def agent_pairs(batch: Batch, cidx: np.ndarray, centers: np.ndarray, speeds: np.ndarray, lookahead: float):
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
class Pairs:
    """(plan, agent) pairs that survived the broad phase, with their per-step centres gathered."""

    plan: np.ndarray  # (P,)
    agent: np.ndarray  # (P,) global agent id in the batch's flat agent table
    ex: np.ndarray  # (P, T) ego box centre, float32, relative to the scene's ego pose
    ey: np.ndarray
    ax: np.ndarray  # (P, T) agent centre, same frame
    ay: np.ndarray
    valid: np.ndarray  # (P, T)
    reach2: np.ndarray  # (P, 1) squared sum of circumradii (plus a margin)
    d2: np.ndarray  # (P, T) squared centre distance at the same step


def near_in_windows(batch: Batch, states: np.ndarray, centers: np.ndarray, trig: tuple[np.ndarray, np.ndarray],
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
        r = (batch.radius[gid] + (EGO_RADIUS + CULL_MARGIN + WINDOW_SLACK))[:, None]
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


def gather_pairs(batch: Batch, cidx: np.ndarray, states: np.ndarray, centers: np.ndarray,
                 trig: tuple[np.ndarray, np.ndarray] | None = None) -> Pairs:  # fmt: skip
    """The broad phase's pairs (the finer per-window test too when ``trig`` is given) with their culls' inputs."""
    horizon = max(ttc.PROJECTION_STEPS) * DT
    pi, gid = agent_pairs(batch, cidx, centers, states[..., SPEED], horizon)
    if trig is not None:  # the finer broad phase, per time window
        keep = near_in_windows(batch, states, centers, trig, pi, gid)
        pi, gid = pi[keep], gid[keep]
    rel = (centers - batch.origin[cidx][:, None, :]).astype(np.float32)
    ex, ey = rel[pi, :, 0], rel[pi, :, 1]
    ax, ay = batch.ax[gid], batch.ay[gid]
    dx, dy = ex - ax, ey - ay
    return Pairs(
        plan=pi,
        agent=gid,
        ex=ex,
        ey=ey,
        ax=ax,
        ay=ay,
        valid=batch.valid[gid],
        reach2=((EGO_RADIUS + batch.radius[gid] + CULL_MARGIN) ** 2).astype(np.float32)[:, None],
        d2=dx * dx + dy * dy,
    )


def _find_hits_numpy(batch: Batch, cidx: np.ndarray, states: np.ndarray, centers: np.ndarray,
                     trig: tuple[np.ndarray, np.ndarray], vx64: np.ndarray, vy64: np.ndarray) -> Hits:  # fmt: skip
    pairs = gather_pairs(batch, cidx, states, centers, trig)
    empty = np.zeros(0, dtype=np.int64)
    if not len(pairs.plan):
        return Hits(empty, empty, empty, empty, empty, empty, empty)
    # same step
    p, t = np.nonzero(pairs.valid & (pairs.d2 <= pairs.reach2))
    i, a = pairs.plan[p], pairs.agent[p]
    g, c = batch.xyhv[a, t], centers[i, t]
    hit = obb_intersect(c[:, 0], c[:, 1], states[i, t, 2], EGO_HALF_LENGTH, EGO_HALF_WIDTH, g[:, 0], g[:, 1], g[:, 2],
                        batch.hl[a], batch.hw[a])  # fmt: skip
    same = (i[hit], a[hit], t[hit])
    # projected: the ego centre moved k steps along its heading at |speed|, against the agent k steps later
    # (shifted views of the gathered (P, T) arrays; only close candidates are gathered)
    vx, vy = vx64.astype(np.float32)[pairs.plan], vy64.astype(np.float32)[pairs.plan]
    out = [[], [], [], []]
    for j, k in enumerate(ttc.PROJECTION_STEPS):
        if k == 0:
            continue
        tt = N_STATES - k
        dx = pairs.ex[:, :tt] + k * vx[:, :tt] - pairs.ax[:, k:]
        dy = pairs.ey[:, :tt] + k * vy[:, :tt] - pairs.ay[:, k:]
        p, t = np.nonzero((dx * dx + dy * dy <= pairs.reach2) & pairs.valid[:, k:])
        i, a = pairs.plan[p], pairs.agent[p]
        g = batch.xyhv[a, t + k]
        cx = centers[i, t, 0] + k * vx64[i, t]
        cy = centers[i, t, 1] + k * vy64[i, t]
        hit = obb_intersect(cx, cy, states[i, t, 2], EGO_HALF_LENGTH, EGO_HALF_WIDTH, g[:, 0], g[:, 1], g[:, 2],
                            batch.hl[a], batch.hw[a])  # fmt: skip
        for lst, v in zip(out, (i[hit], a[hit], t[hit], np.full(int(hit.sum()), j)), strict=True):
            lst.append(v)
    return Hits(*same, *(np.concatenate(v).astype(np.int64) for v in out))


# ------------------------------------------------------------------------------------------------ numba backend
_N_WINDOWS = len(PAIR_WINDOW_STARTS)
_PROJECTIONS = np.array(ttc.PROJECTION_STEPS, dtype=np.int64)
_HORIZON = max(ttc.PROJECTION_STEPS) * DT
_FARTHEST = float(max(ttc.PROJECTION_STEPS))


@kernels.jit
def _obb(cx1, cy1, c1, s1, hl1, hw1, cx2, cy2, c2, s2, hl2, hw2):  # pragma: no cover - compiled
    """:func:`~rtw_drive.scoring.geometry.obb_intersect` for one pair of boxes given their headings' cosine and sine
    (the same operations in the same order)."""
    dx, dy = cx2 - cx1, cy2 - cy1
    cd = abs(c1 * c2 + s1 * s2)
    sd = abs(c1 * s2 - s1 * c2)
    if not abs(dx * c1 + dy * s1) <= hl1 + hl2 * cd + hw2 * sd + OBB_EPS:
        return False
    if not abs(-dx * s1 + dy * c1) <= hw1 + hl2 * sd + hw2 * cd + OBB_EPS:
        return False
    if not abs(dx * c2 + dy * s2) <= hl2 + hl1 * cd + hw1 * sd + OBB_EPS:
        return False
    return abs(-dx * s2 + dy * c2) <= hw2 + hl1 * sd + hw1 * cd + OBB_EPS


@kernels.jit_alloc
def _push(buf, n, row):  # pragma: no cover - compiled
    """Append ``row`` to the growing (capacity, width) table ``buf`` holding ``n`` rows; returns the table."""
    if n == buf.shape[0]:
        bigger = np.empty((2 * buf.shape[0], buf.shape[1]), dtype=buf.dtype)
        bigger[:n] = buf[:n]
        buf = bigger
    for j in range(buf.shape[1]):
        buf[n, j] = row[j]
    return buf


@kernels.jit_alloc
def _hits_kernel(rows, agent_offset, agent_count, cx, cy, cos_h, sin_h, vx, vy, max_speed, xyhv, a_cos, a_sin, valid,
                 hl, hw, radius, bounds, window_bounds):  # pragma: no cover - compiled  # fmt: skip
    """:func:`find_hits` plan by plan: the swept-bounds and per-window tests of the numpy broad phase, then per step
    the centre-distance cull (float64, the same margin) and the exact test of the same step and of each projection.
    Returns the (K, 3) same-step hits (plan, agent, step) and the (M, 4) projected ones (plan, agent, step, index)."""
    n, n_t = cx.shape
    same = np.empty((64, 3), dtype=np.int64)
    proj = np.empty((64, 4), dtype=np.int64)
    n_same = 0
    n_proj = 0
    row = np.empty(4, dtype=np.int64)
    wlo = np.empty((_N_WINDOWS, 2))
    whi = np.empty((_N_WINDOWS, 2))
    wb = window_bounds
    for i in range(n):
        s = rows[i]
        a0, na = agent_offset[s], agent_count[s]
        if na == 0:
            continue
        reach = EGO_RADIUS + CULL_MARGIN + max_speed[i] * _HORIZON
        xmin, xmax, ymin, ymax = cx[i, 0], cx[i, 0], cy[i, 0], cy[i, 0]
        for t in range(1, n_t):
            xmin, xmax = min(xmin, cx[i, t]), max(xmax, cx[i, t])
            ymin, ymax = min(ymin, cy[i, t]), max(ymax, cy[i, t])
        # per window: the box of the centres and of their projections up to 0.9 s ahead
        for w in range(_N_WINDOWS):
            t0 = w * PAIR_WINDOW_WIDTH
            t1 = n_t if w == _N_WINDOWS - 1 else t0 + PAIR_WINDOW_WIDTH
            for t in range(t0, t1):
                # the farthest projection (9 steps); a projection k <= 9 steps ahead lies between it and the centre
                ahead_x = 0.0 if np.isnan(vx[i, t]) else _FARTHEST * vx[i, t]
                ahead_y = 0.0 if np.isnan(vy[i, t]) else _FARTHEST * vy[i, t]
                lox, hix = min(cx[i, t], cx[i, t] + ahead_x), max(cx[i, t], cx[i, t] + ahead_x)
                loy, hiy = min(cy[i, t], cy[i, t] + ahead_y), max(cy[i, t], cy[i, t] + ahead_y)
                if t == t0:
                    wlo[w, 0], whi[w, 0], wlo[w, 1], whi[w, 1] = lox, hix, loy, hiy
                else:
                    wlo[w, 0], whi[w, 0] = min(wlo[w, 0], lox), max(whi[w, 0], hix)
                    wlo[w, 1], whi[w, 1] = min(wlo[w, 1], loy), max(whi[w, 1], hiy)
        for a in range(a0, a0 + na):
            r = radius[a]
            if not (xmin - reach <= bounds[a, 2] + r and xmax + reach >= bounds[a, 0] - r
                    and ymin - reach <= bounds[a, 3] + r and ymax + reach >= bounds[a, 1] - r):  # fmt: skip
                continue
            rw = r + (EGO_RADIUS + CULL_MARGIN + WINDOW_SLACK)
            reach2 = (EGO_RADIUS + r + CULL_MARGIN) ** 2
            for w in range(_N_WINDOWS):  # the window bounds read in place (a view would be reference-counted)
                if not (wlo[w, 0] - rw <= wb[2, a, w] and whi[w, 0] + rw >= wb[0, a, w] and wlo[w, 1] - rw <= wb[3, a, w]
                        and whi[w, 1] + rw >= wb[1, a, w]):  # fmt: skip
                    continue
                t0 = w * PAIR_WINDOW_WIDTH
                t1 = n_t if w == _N_WINDOWS - 1 else t0 + PAIR_WINDOW_WIDTH
                for t in range(t0, t1):
                    ex, ey, c1, s1 = cx[i, t], cy[i, t], cos_h[i, t], sin_h[i, t]
                    if valid[a, t]:
                        dx, dy = ex - xyhv[a, t, 0], ey - xyhv[a, t, 1]
                        if dx * dx + dy * dy <= reach2 and _obb(ex, ey, c1, s1, EGO_HALF_LENGTH, EGO_HALF_WIDTH,
                                                                xyhv[a, t, 0], xyhv[a, t, 1], a_cos[a, t], a_sin[a, t],
                                                                hl[a], hw[a]):  # fmt: skip
                            row[0], row[1], row[2] = i, a, t
                            same = _push(same, n_same, row)
                            n_same += 1
                    if np.isnan(vx[i, t]):
                        continue
                    for j in range(1, len(_PROJECTIONS)):
                        k = _PROJECTIONS[j]
                        tk = t + k
                        if tk >= n_t:
                            break
                        if not valid[a, tk]:
                            continue
                        px = ex + k * vx[i, t]
                        py = ey + k * vy[i, t]
                        dx, dy = px - xyhv[a, tk, 0], py - xyhv[a, tk, 1]
                        if dx * dx + dy * dy <= reach2 and _obb(px, py, c1, s1, EGO_HALF_LENGTH, EGO_HALF_WIDTH,
                                                                xyhv[a, tk, 0], xyhv[a, tk, 1], a_cos[a, tk],
                                                                a_sin[a, tk], hl[a], hw[a]):  # fmt: skip
                            row[0], row[1], row[2], row[3] = i, a, t, j
                            proj = _push(proj, n_proj, row)
                            n_proj += 1
    return same[:n_same].copy(), proj[:n_proj].copy()


@kernels.jit
def _waypoint_kernel(rows, agent_offset, agent_count, cx, cy, cos_h, sin_h, steps, xyhv, a_cos, a_sin, valid, hl, hw,
                     radius, bounds, out):  # pragma: no cover - compiled  # fmt: skip
    """:func:`waypoint_overlaps` plan by plan: the bounds test, the centre-distance cull and the exact test."""
    n, n_k = cx.shape
    for i in range(n):
        s = rows[i]
        xmin, xmax, ymin, ymax = cx[i, 0], cx[i, 0], cy[i, 0], cy[i, 0]
        for j in range(1, n_k):
            xmin, xmax = min(xmin, cx[i, j]), max(xmax, cx[i, j])
            ymin, ymax = min(ymin, cy[i, j]), max(ymax, cy[i, j])
        for a in range(agent_offset[s], agent_offset[s] + agent_count[s]):
            r = radius[a]
            reach = EGO_RADIUS + r
            if not (xmin - EGO_RADIUS <= bounds[a, 2] + r and xmax + EGO_RADIUS >= bounds[a, 0] - r
                    and ymin - EGO_RADIUS <= bounds[a, 3] + r and ymax + EGO_RADIUS >= bounds[a, 1] - r):  # fmt: skip
                continue
            for j in range(n_k):
                t = steps[j]
                if out[i, j] or not valid[a, t]:
                    continue
                gx, gy = xyhv[a, t, 0], xyhv[a, t, 1]
                dx, dy = cx[i, j] - gx, cy[i, j] - gy
                if dx * dx + dy * dy > reach * reach:
                    continue
                out[i, j] = _obb(cx[i, j], cy[i, j], cos_h[i, j], sin_h[i, j], EGO_HALF_LENGTH, EGO_HALF_WIDTH, gx, gy,
                                 a_cos[a, t], a_sin[a, t], hl[a], hw[a])  # fmt: skip
