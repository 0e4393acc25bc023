"""The rule-based human driver that produces each generated scene's human trajectory.

Longitudinal: the Intelligent Driver Model (IDM, Treiber et al. 2000) with a jerk limit, towards a
desired speed that anticipates curves (lateral-acceleration and yaw-rate caps) and speed limits.
Lateral: lane following along the route centreline plus a smooth lateral offset ("nudge") around
static obstacles that partly block the lane, when the lane (or a free adjacent lane) leaves room.

The driver sees the other agents' actual futures (a good human predicts well), and treats them as:

- *aligned* agents (heading within 35 degrees of the route there: lead vehicles, cut-ins, merging
  vehicles) as IDM leaders at their current position once they occupy the ego's path within
  ``cut_in_window`` seconds;
- *crossing* agents (crossing or oncoming vehicles on a turn, pedestrians on a crosswalk) as a stopped
  obstacle at the conflict point whenever they will occupy the ego's path within the style's
  ``yield_window`` (gap acceptance);
- red and yellow lights on the route as a stop line, unless the light changed too late to stop
  comfortably (then it goes on, as drivers do on yellow).

Each scene samples a :class:`DriverStyle`, so that demonstrations vary as real drivers do.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from rtw_drive.scenes.roads import Polyline, _gradient
from rtw_drive.scenes.scene import DT, LIGHT_RED, LIGHT_YELLOW, N_PAST, N_STATES
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH

__all__ = ["DriveResult", "DriverStyle", "drive", "sample_style"]

#: at most this yaw rate is planned on curves (rad/s); the comfort bound is 0.95
MAX_YAW_RATE = 0.55
#: at most this yaw acceleration is planned where the curvature changes (rad/s^2); the bound is 1.93
MAX_YAW_ACCEL = 1.0
#: hard braking limit (m/s^2), inside the comfort bound of -4.05
MAX_BRAKE = 3.8
#: jerk allowed when the IDM asks for more than the comfortable deceleration (m/s^3)
URGENT_JERK = 3.0
#: agents within 35 degrees of the route heading move along it (leaders) or against it (oncoming)
_COS_ALIGNED = float(np.cos(np.radians(35.0)))
_STEPS = np.arange(N_STATES)[None, :]
_TAU_PAST = np.arange(N_PAST - 1, -1, -1) * DT  #: time before t = 0 of each past pose
_TAU_PAST2 = _TAU_PAST**2


@dataclass(frozen=True)
class DriverStyle:
    """One driver's preferences.

    :param speed_factor: desired speed relative to the speed limit
    :param time_headway: IDM desired time gap (s)
    :param min_gap: IDM standstill gap (m)
    :param max_accel: IDM maximum acceleration (m/s^2)
    :param comfort_decel: IDM comfortable deceleration (m/s^2)
    :param lateral_accel: lateral acceleration accepted in curves (m/s^2)
    :param jerk: longitudinal jerk limit in normal driving (m/s^3)
    :param yield_window: gap acceptance for crossing agents and pedestrians (s)
    :param lateral_clearance: clearance kept to static obstacles when nudging (m)
    """

    speed_factor: float
    time_headway: float
    min_gap: float
    max_accel: float
    comfort_decel: float
    lateral_accel: float
    jerk: float
    yield_window: float
    lateral_clearance: float

    def to_dict(self) -> dict[str, float]:
        return {k: round(float(getattr(self, k)), 6) for k in _STYLE_FIELDS}


_STYLE_FIELDS = tuple(f.name for f in fields(DriverStyle))


def sample_style(rng: Any, hard: bool = False) -> DriverStyle:
    """Draw a driver style (ranges and rationale in docs/scenes.md).

    :param rng: the scene's random stream (anything with ``random(size)``, e.g. a numpy Generator)
    :param hard: navhard: somewhat more assertive drivers (shorter headways and gap acceptance)
    """
    u = rng.random(9)
    return DriverStyle(
        speed_factor=0.90 + 0.18 * u[0],
        time_headway=(0.9 + 0.6 * u[1]) if hard else (1.1 + 0.8 * u[1]),
        min_gap=2.0 + 1.0 * u[2],
        max_accel=1.0 + 0.8 * u[3],
        comfort_decel=1.6 + 1.0 * u[4],
        lateral_accel=1.6 + 1.0 * u[5],
        jerk=1.6 + 1.0 * u[6],
        yield_window=(2.0 + 1.0 * u[7]) if hard else (2.5 + 1.5 * u[7]),
        lateral_clearance=0.35 + 0.3 * u[8],
    )


@dataclass
class DriveResult:
    """The human trajectory and its initial state.

    :param states: (41, 4) x, y, heading, speed of the rear axle
    :param past_poses: (16, 3) poses at -1.5 ... 0 s
    :param acceleration: longitudinal acceleration at t = 0
    :param yaw_rate: yaw rate at t = 0
    :param s: (41,) arc length along the route
    :param accel: (41,) longitudinal acceleration profile
    :param nudge: largest lateral offset used (m, left positive)
    """

    states: np.ndarray
    past_poses: np.ndarray
    acceleration: float
    yaw_rate: float
    s: np.ndarray
    accel: np.ndarray
    nudge: float


class _Offset:
    """Lateral offset profile d(s): plateaus with quintic ramps, combined by largest magnitude."""

    def __init__(self) -> None:
        self.pieces: list[tuple[float, float, float, float, float]] = []

    def add(self, a: float, b: float, c: float, e: float, value: float) -> None:
        self.pieces.append((a, b, c, e, value))

    def __call__(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        out = np.zeros_like(s)
        for a, b, c, e, v in self.pieces:
            up = np.clip((s - a) / max(b - a, 1e-6), 0.0, 1.0)
            down = np.clip((e - s) / max(e - c, 1e-6), 0.0, 1.0)
            t = np.minimum(up, down)
            val = v * (10 * t**3 - 15 * t**4 + 6 * t**5)
            out = np.where(np.abs(val) > np.abs(out), val, out)
        return out


def _box_corners(x, y, h, length, width) -> np.ndarray:
    c, s = np.cos(h), np.sin(h)
    dl, dw = 0.5 * length, 0.5 * width
    ox = np.stack([dl * c - dw * s, dl * c + dw * s, -dl * c + dw * s, -dl * c - dw * s], axis=-1)
    oy = np.stack([dl * s + dw * c, dl * s - dw * c, -dl * s - dw * c, -dl * s + dw * c], axis=-1)
    return np.stack([x[..., None] + ox, y[..., None] + oy], axis=-1)


def _window_min(x: np.ndarray, width: int) -> np.ndarray:
    """Minimum over the next ``width`` steps (this one included) along axis 1, inf beyond the end.

    Doubling windows (log2(width) ``np.minimum`` calls): the same values as a sliding-window minimum,
    without its per-call overhead.
    """
    n, t = x.shape
    m = np.concatenate([x, np.full((n, width), np.inf)], axis=1)
    span = 1
    while 2 * span <= width:
        m = np.minimum(m[:, :-span], m[:, span:])  # min over [k, k + 2 span)
        span *= 2
    # two overlapping windows of length span cover [k, k + width)
    return np.minimum(m[:, :t], m[:, width - span : width - span + t])


def _plan_nudges(
    route: Polyline,
    s0: float,
    v0: float,
    style: DriverStyle,
    agent_states: np.ndarray,
    agent_length: np.ndarray,
    agent_width: np.ndarray,
    agent_nudgeable: np.ndarray,
    room_left: float,
    room_right: float,
) -> tuple[_Offset, np.ndarray]:
    """Lateral offset profile around the static obstacles that intrude into the path, and which ones it clears."""
    n = len(agent_states)
    half_w = 0.5 * EGO_WIDTH
    offset = _Offset()
    handled = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(agent_nudgeable)
    if len(idx):
        st = agent_states[idx, 0]
        corners = _box_corners(st[:, 0], st[:, 1], st[:, 2], agent_length[idx], agent_width[idx]).reshape(-1, 2)
        cs, cd, _ = route.project(corners)
        cs, cd = cs.reshape(-1, 4), cd.reshape(-1, 4)
        ramp = max(15.0, 3.0 * v0)
        for r, i in enumerate(idx):
            s_lo, s_hi = cs[r].min(), cs[r].max()
            d_lo, d_hi = cd[r].min(), cd[r].max()
            if s_hi < s0 - EGO_REAR or s_lo > route.length:
                continue
            need = half_w + style.lateral_clearance
            if d_lo > need or d_hi < -need:
                handled[i] = True  # clear of the ego path already
                continue
            if 0.5 * (d_lo + d_hi) < 0:
                value = d_hi + need
                ok = value <= room_left
            else:
                value = d_lo - need
                ok = -value <= room_right
            if not ok:
                continue
            b = s_lo - EGO_FRONT - 2.0
            c = s_hi + EGO_REAR + 2.0
            a = max(b - ramp, s0 + 1.0 - 0.0)
            if a >= b - 4.0:
                continue  # too late to swerve comfortably: stop behind it instead
            offset.add(a, b, c, c + ramp, value)
            handled[i] = True
    return offset, handled


def _path_obstacles(
    route, s0, v0, style, offset, handled, agent_states, agent_length, agent_width, agent_is_ped, cut_in_window
):
    """(41, m) arc length of the obstacle each relevant agent makes on the route at each step (inf: none), and speeds."""
    n = len(agent_states)
    half_w = 0.5 * EGO_WIDTH
    T = N_STATES
    obs_s = np.empty((T, 0))  # no obstacles (zero-size: nothing to fill)
    obs_v = np.empty((T, 0))
    near_idx = np.empty(0, dtype=np.int64)
    if n:
        # only the stretch of route the ego can reach, and only the agents that come near it
        reach = s0 + v0 * 4.0 + 8.0 * style.max_accel + 40.0
        near, s_off = route.window(s0 - 15.0, reach)
        if len(near.s) == 2:
            near_idx = np.flatnonzero(~handled)  # projecting on one segment is cheap: no cull
        else:
            diag_all = 0.5 * np.hypot(agent_length, agent_width)
            _, dc, _ = near.project(agent_states[:, ::10, :2].reshape(-1, 2))
            slack = 0.5 * agent_states[:, :, 3].max(axis=1) + diag_all + half_w + 1.6
            near_idx = np.flatnonzero((np.abs(dc.reshape(n, -1)).min(axis=1) < slack) & ~handled)
    if len(near_idx):
        sub = agent_states[near_idx]
        m_n = len(near_idx)
        # projected every 0.2 s, linearly interpolated in between (agents move smoothly)
        full = np.empty((3, m_n, T))
        for row, half in zip(full, near.project(sub[:, ::2, :2].reshape(-1, 2)), strict=True):
            half = half.reshape(m_n, -1)
            row[:, ::2] = half
            row[:, 1::2] = 0.5 * (half[:, :-1] + half[:, 1:])
        sr, dr, hr = full
        sr += s_off
        agent_length, agent_width = agent_length[near_idx], agent_width[near_idx]
        agent_is_ped = agent_is_ped[near_idx]  # (handled agents are not in near_idx)
        dh = np.cos(sub[:, :, 2] - hr)
        parallel = (np.abs(dh) > _COS_ALIGNED) & ~agent_is_ped[:, None]
        aligned = parallel & (dh > 0)  # same direction: a leader; opposite: oncoming, a conflict
        diag = 0.5 * np.hypot(agent_length, agent_width)[:, None]
        lat_r = np.where(parallel, 0.5 * agent_width[:, None], diag)
        margin = np.where(agent_is_ped[:, None], 1.0, np.where(aligned, 0.3, 0.6))
        d_ego = offset(sr) if offset.pieces else 0.0
        occ = (np.abs(dr - d_ego) < half_w + lat_r + margin) & (sr > -5.0) & (sr < route.length + 5.0)
        # an agent that never occupies the ego's path blocks nothing: the rest is per agent, keep the others
        hit = occ.any(axis=1)
        if not hit.any():
            return obs_s, obs_v
        if not hit.all():
            occ, aligned, parallel, sr, dh, diag = occ[hit], aligned[hit], parallel[hit], sr[hit], dh[hit], diag[hit]
            agent_length, sub = agent_length[hit], sub[hit]
        agent_states = sub
        lon_r = np.where(parallel, 0.5 * agent_length[:, None], diag)
        back = sr - lon_r
        # next occupancy step at or after each step (T if never)
        steps = np.where(occ, _STEPS, T)
        nxt = np.minimum.accumulate(steps[:, ::-1], axis=1)[:, ::-1]
        wait = np.where(nxt < T, nxt - _STEPS, 10 * T)
        win_a = round(cut_in_window / DT)
        win_c = round(style.yield_window / DT)
        # a crossing or oncoming agent blocks the route at the nearest point it occupies within the window
        conflict_back = _window_min(np.where(occ, back, np.inf), win_c + 1)
        aligned_now = aligned
        blk_a = aligned_now & (wait <= win_a)
        blk_c = ~aligned_now & (wait <= win_c)
        obs = np.where(blk_a, back, np.where(blk_c, conflict_back, np.inf))
        vel = np.where(blk_a, np.maximum(agent_states[:, :, 3] * dh, 0.0), 0.0)
        relevant = np.isfinite(obs).any(axis=1)  # agents that block the route at some step
        obs_s, obs_v = obs[relevant].T.copy(), vel[relevant].T.copy()
    return obs_s, obs_v


def _desired_speed_table(
    route: Polyline, speed_limits: np.ndarray, style: DriverStyle, s0: float, v0: float
) -> tuple[list[float], float]:
    """Desired speed every ``ds_grid`` m from ``s0`` (list) and the grid step."""
    if len(route.s) == 2 and speed_limits.min() == speed_limits.max():
        # a straight route with one limit: the desired speed is that limit everywhere
        return [max(float(speed_limits[0]) * style.speed_factor, 0.5)], 1e9
    # the most restrictive of the speed limits and curves ahead, reachable at the comfortable
    # deceleration, tabulated every metre over the reachable range
    kappa = np.abs(route.curvature)
    kap = np.maximum(kappa, 1e-6)
    v_curve = np.minimum(np.sqrt(style.lateral_accel / kap), MAX_YAW_RATE / kap)
    if len(rs := route.s) > 2:
        # yaw acceleration v^2 dkappa/ds stays below MAX_YAW_ACCEL where the curvature changes
        dk = np.maximum(np.abs(_gradient(route.curvature, rs)), 1e-6)
        v_curve = np.minimum(v_curve, np.sqrt(MAX_YAW_ACCEL / dk))
    v_allow = np.minimum(speed_limits * style.speed_factor, v_curve)
    b_c = style.comfort_decel
    rs = route.s
    ds_grid = 1.0
    grid = s0 + ds_grid * np.arange(int((v0 * 4.0 + 0.5 * 4.0 * 4.0 * style.max_accel * 4.0) / ds_grid) + 4)
    rel = rs[None, :] - grid[:, None]
    vd = np.where(rel >= -2.0, np.sqrt(v_allow[None, :] ** 2 + 2.0 * b_c * np.maximum(rel, 0.0)), np.inf).min(axis=1)
    vd = np.where(np.isfinite(vd), vd, v_allow[-1])
    vd = np.minimum(vd, np.interp(grid, rs, v_allow))  # the limit where the ego is (not only at vertices ahead)
    v_des_tab = np.maximum(vd, 0.5).tolist()
    return v_des_tab, ds_grid


def _longitudinal(
    s0: float,
    v0: float,
    style: DriverStyle,
    v_des_tab: list[float],
    ds_grid: float,
    obs_s: np.ndarray,
    obs_v: np.ndarray,
    lights: Sequence[tuple[float, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """IDM with a jerk limit over the 41 steps: arc length, speed, acceleration and the initial acceleration."""
    T = N_STATES
    b_c = style.comfort_decel
    n_tab = len(v_des_tab)
    s, v = float(s0), float(v0)
    a_prev = a0 = 0.0
    committed = [False] * len(lights)
    light_rows = [(float(stop_s), np.asarray(states).tolist()) for stop_s, states in lights]
    obs_rows = obs_s.tolist()
    n_obs = obs_s.shape[1]
    vel_rows = obs_v.tolist()
    S, V, A = [0.0] * T, [0.0] * T, [0.0] * T
    amax, T_h, smin, jerk = style.max_accel, style.time_headway, style.min_gap, style.jerk
    sq = 2.0 * (amax * b_c) ** 0.5
    inf = float("inf")
    for k in range(T):
        gi = int((s - s0) / ds_grid)
        v_des = v_des_tab[gi if gi < n_tab else n_tab - 1]
        r = v / v_des
        a_free = amax * (1.0 - r * r * r * r)
        if a_free < -b_c:
            a_free = -b_c
        # nearest obstacle ahead
        front = s + EGO_FRONT
        gap, v_lead = inf, 0.0
        if n_obs:
            best = inf
            for o, vo in zip(obs_rows[k], vel_rows[k], strict=True):
                if s < o < best:
                    best, v_lead = o, vo
            gap = best - front
        for li, (stop_s, states) in enumerate(light_rows):
            stop_gap = stop_s - front
            if stop_gap < -0.5 or committed[li]:
                continue
            st = states[k]
            if st == LIGHT_RED or st == LIGHT_YELLOW:
                need = v * v / (2.0 * max(stop_gap - 0.5, 0.05))
                if (st == LIGHT_YELLOW and need > 3.0) or need > MAX_BRAKE + 1.0:
                    committed[li] = True  # too late to stop: go on
                    continue
                g = stop_gap - 1.0 + smin  # stop about 1 m before the line
                if g < gap:
                    gap, v_lead = g, 0.0
        if gap < inf:
            dyn = v * T_h + v * (v - v_lead) / sq
            q = (smin + (dyn if dyn > 0.0 else 0.0)) / (gap if gap > 0.3 else 0.3)
            a_cmd = a_free - amax * q * q
        else:
            a_cmd = a_free
        if k == 0:
            # the past 1.5 s had this acceleration already (a driver who must brake is braking)
            a = min(max(a_cmd, -0.8 * MAX_BRAKE), amax, v / 1.6)
            if v < 0.1:
                a = 0.0
            a0 = a
        else:
            jl = (jerk if a_cmd > -b_c else URGENT_JERK) * DT
            da = a_cmd - a_prev
            da = -jl if -jl > da else da
            a = a_prev + (jl if jl < da else da)  # a_prev + clip(da, -jl, jl)
            a = -MAX_BRAKE if -MAX_BRAKE > a else a
            a = amax if amax < a else a
            if a < 0.0 and v < 2.0:
                # soft stop (no jerk spike at standstill), unless the gap left needs more
                a = max(a, -max(1.5 * v, 1.3 * v * v / (2.0 * max(gap - 1.0, 0.1))))
        S[k], V[k], A[k] = s, v, a
        ds = v * DT + 0.5 * a * DT * DT
        s += ds if ds >= 0.0 else 0.0  # max(ds, 0.0)
        vn = v + a * DT
        v = vn if vn >= 0.0 else 0.0
        a_prev = a
    S, V, A = np.array(S), np.array(V), np.array(A)
    return S, V, A, a0


def drive(
    route: Polyline,
    speed_limits: np.ndarray,
    s0: float,
    v0: float,
    style: DriverStyle,
    agent_states: np.ndarray,
    agent_length: np.ndarray,
    agent_width: np.ndarray,
    agent_is_ped: np.ndarray,
    agent_nudgeable: np.ndarray,
    lights: Sequence[tuple[float, np.ndarray]] = (),
    room_left: float = 0.0,
    room_right: float = 0.0,
    cut_in_window: float = 1.0,
) -> DriveResult:
    """Drive the route for 4 s.

    :param route: the route centreline
    :param speed_limits: (N,) speed limit (m/s) at each route vertex
    :param s0: initial arc length of the rear axle on the route
    :param v0: initial speed
    :param style: the driver's style
    :param agent_states: (n, 41, 4) other agents' states
    :param agent_length: (n,) box lengths
    :param agent_width: (n,) box widths
    :param agent_is_ped: (n,) bool, pedestrians (and cyclists crossing) get a larger margin
    :param agent_nudgeable: (n,) bool, static obstacles the driver may pass with a lateral offset
    :param lights: (stop arc length on the route, (41,) light states) per signalised stop line
    :param room_left: largest lateral offset of the ego centre to the left (m) for nudging
    :param room_right: largest lateral offset to the right (m)
    :param cut_in_window: anticipation of aligned agents entering the ego's path (s)
    """
    offset, handled = _plan_nudges(route, s0, v0, style, agent_states, agent_length, agent_width, agent_nudgeable,
                                   room_left, room_right)  # fmt: skip
    obs_s, obs_v = _path_obstacles(route, s0, v0, style, offset, handled, agent_states, agent_length, agent_width,
                                   agent_is_ped, cut_in_window)  # fmt: skip
    v_des_tab, ds_grid = _desired_speed_table(route, speed_limits, style, s0, v0)
    S, V, A, a0 = _longitudinal(s0, v0, style, v_des_tab, ds_grid, obs_s, obs_v, lights)
    # ---------------------------------------------------------------- poses
    s_past = s0 - v0 * _TAU_PAST + 0.5 * a0 * _TAU_PAST2
    s_all = np.concatenate([s_past, S])
    if offset.pieces:
        d_all = offset(s_all)
        dd = (offset(s_all + 0.05) - offset(s_all - 0.05)) / 0.1
    else:
        d_all = np.zeros_like(s_all)
        dd = d_all
    x, y, h = route.interp_offset(s_all, d_all)
    h = h + np.arctan(dd)
    past = np.empty((N_PAST, 3))
    past[:, 0], past[:, 1], past[:, 2] = x[:N_PAST], y[:N_PAST], h[:N_PAST]
    states = np.empty((len(V), 4))
    states[:, 0], states[:, 1], states[:, 2], states[:, 3] = x[N_PAST:], y[N_PAST:], h[N_PAST:], V
    # yaw rate at t = 0: central difference of the driven headings (consistent with past and future)
    yaw_rate = float((h[N_PAST + 1] - h[N_PAST - 2]) / (2.0 * DT))
    nudge = float(d_all[np.argmax(np.abs(d_all))]) if offset.pieces else 0.0
    return DriveResult(states, past, float(a0), yaw_rate, S, A, nudge)
