"""Batched LQR tracker and kinematic bicycle model (docs/scoring.md section 2).

This follows nuPlan's ``LQRTracker`` / ``KinematicBicycleModel`` in the batched form NAVSIM's PDM
simulator uses, vectorised over any number of plans:

1. The reference (41 rear-axle poses at 10 Hz, t = 0 included) is turned once per plan into a velocity
   profile and a curvature profile by the two regularised least-squares fits of nuPlan's
   ``get_velocity_curvature_profiles_with_derivatives_from_poses`` (jerk penalty 1e-4, curvature-rate
   penalty 1e-2, initial-curvature penalty 1e-10). The velocity fit's normal matrix does not depend on
   the plan (cos^2 + sin^2 = 1), so it is one constant 40 x 40 matrix applied to the displacements
   projected on the reference headings; the curvature fit is solved as an equivalent tridiagonal system
   (same minimiser, see :func:`_fit_curvature`).

   With ``navsim_compat=True`` (the default) the velocity fit uses NAVSIM's acceleration-difference
   matrix, which its batch tracker builds wrongly (quirk 1: the penalty falls on a_0 ... a_36 themselves
   and on a_38 - a_37, see :func:`acceleration_difference_matrix`); ``navsim_compat=False`` uses nuPlan's.
2. At each of the 40 steps, from the current simulated state:

   - the reference velocity is the fitted velocity ``tracking_horizon`` (10) steps ahead (clipped to the
     end), the curvature profile the next 10 fitted curvatures (padded with the last one);
   - if both the current and the reference speed are <= 0.2 m/s, a proportional stopping controller
     (gain 0.5) gives the acceleration and zero steering rate;
   - otherwise the longitudinal one-step LQR (state cost 10, input cost 1, constant acceleration over the
     1 s horizon) gives the acceleration, and the lateral one-step LQR (states lateral error, heading
     error, steering angle; costs (1, 10, 0), input cost 1; linear time-varying dynamics over 10 steps with
     the velocity implied by the acceleration command and the curvature profile) gives the steering rate.
     The lateral error and heading error are taken against the reference pose at the current step;
     the heading and steering entries of the predicted error are wrapped to [-pi, pi).

3. The kinematic bicycle on the rear axle propagates the state by one Euler step of 0.1 s after first-order
   lags on the commands (acceleration time constant 0.2 s, steering-angle time constant 0.05 s); the
   steering angle is clipped to +-pi/3; yaw rate = v tan(steering) / wheelbase.

The initial state is the caller's: the scorer starts NAVSIM's way from steering 0 and yaw rate 0 (quirk 3)
or, corrected, from :func:`initial_steering` of the scene's yaw rate.

State layout of the output (index constants below): x, y, heading, speed, acceleration, yaw rate,
steering angle, steering rate, yaw acceleration.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.vehicle import EGO_WHEELBASE
from rtw_drive.scoring.geometry import interpolate_plan
from rtw_drive.scoring.rowwise import cols_matmul

X, Y, HEADING, SPEED, ACCEL, YAW_RATE, STEER, STEER_RATE, YAW_ACCEL = range(9)
N_STATE_FIELDS = 9

DT = 0.1
N_STATES = 41
MAX_STEERING = np.pi / 3
ACCEL_TIME_CONSTANT = 0.2
STEERING_TIME_CONSTANT = 0.05
Q_LONGITUDINAL, R_LONGITUDINAL = 10.0, 1.0
Q_LATERAL = (1.0, 10.0, 0.0)
R_LATERAL = 1.0
TRACKING_HORIZON = 10
JERK_PENALTY = 1e-4
CURVATURE_RATE_PENALTY = 1e-2
INITIAL_CURVATURE_PENALTY = 1e-10
STOPPING_GAIN = 0.5
STOPPING_VELOCITY = 0.2

_VELOCITY_FIT_CACHE: dict[tuple[int, bool], np.ndarray] = {}


def acceleration_difference_matrix(m: int, navsim_compat: bool = True) -> np.ndarray:
    """The (m - 2, m - 1) matrix whose rows the jerk penalty squares, applied to the m - 1 fitted accelerations.

    nuPlan's (``navsim_compat=False``) is the banded difference matrix: row i gives a_{i+1} - a_i. NAVSIM's batch
    tracker writes the -1 diagonal over the +1 one, so that only the last row keeps its +1: rows 0 ... m - 4
    give -a_i and row m - 3 gives a_{m-2} - a_{m-3} (navsim issues #52, #136).
    """
    band = np.zeros((m - 2, m - 1))
    if navsim_compat:
        band[:, 1:] = np.eye(m - 2)
        band[:, :-1] = -np.eye(m - 2)
    else:
        band[:, 1:] += np.eye(m - 2)
        band[:, :-1] -= np.eye(m - 2)
    return band


def _velocity_fit_matrix(m: int, navsim_compat: bool = True) -> np.ndarray:
    """Constant (m, m) matrix V with velocity_profile = p @ V.T for m projected displacements p."""
    key = (m, bool(navsim_compat))
    if key not in _VELOCITY_FIT_CACHE:
        c = np.full(m, DT**2)
        c[0] = DT
        j = np.arange(m)
        count = m - np.maximum(j[:, None], j[None, :])  # rows i >= max(j, k)
        ata = c[:, None] * c[None, :] * count
        band = acceleration_difference_matrix(m, navsim_compat)
        reg = np.concatenate([np.zeros((m - 2, 1)), band], axis=1)
        solve = np.linalg.pinv(ata + JERK_PENALTY * reg.T @ reg)  # (m, m)
        # A^T p = c * reverse-cumsum(p): as a matrix, L[j, i] = c_j for i >= j.
        at = c[:, None] * (j[None, :] >= j[:, None])
        coef = solve @ at  # x = coef @ p, x = [v0, a_0, ..., a_{m-2}]
        integ = np.zeros((m, m))
        integ[:, 0] = 1.0
        integ[1:, 1:] = np.tril(np.ones((m - 1, m - 1))) * DT
        _VELOCITY_FIT_CACHE[key] = integ @ coef
    return _VELOCITY_FIT_CACHE[key]


def fast_wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi) with a floor (much faster than a float modulo or arctan2)."""
    return angle - _TWO_PI * np.floor((angle + np.pi) / _TWO_PI)


_TWO_PI = 2.0 * np.pi


def fit_profiles(poses: np.ndarray, navsim_compat: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles (N, M) fitted to (N, M+1, 3) reference poses (nuPlan's fits; with
    ``navsim_compat`` NAVSIM's acceleration-difference matrix, see :func:`acceleration_difference_matrix`)."""
    vel_t, curv_t = _fit_profiles_t(np.ascontiguousarray(np.moveaxis(poses, 1, 0)), navsim_compat)
    return vel_t.T, curv_t.T


def _fit_profiles_t(poses_t: np.ndarray, navsim_compat: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Time-major version: (M+1, N, 3) poses -> (M, N) velocity and curvature profiles."""
    d = np.diff(poses_t, axis=0)
    h = poses_t[:-1, :, 2]
    proj = d[..., 0] * np.cos(h) + d[..., 1] * np.sin(h)  # (M, N)
    m = proj.shape[0]
    velocity = cols_matmul(_velocity_fit_matrix(m, navsim_compat), proj)  # (M, N), each plan on its own
    dh = fast_wrap(d[..., 2])
    return velocity, _fit_curvature(velocity * DT, dh)


def _fit_curvature(vdt: np.ndarray, dh: np.ndarray) -> np.ndarray:
    """nuPlan's regularised curvature fit, solved as the equivalent tridiagonal system (time-major (M, N)).

    nuPlan fits dh_i = v_i dt k_i with k_i = k_0 + dt * sum_{1 <= j <= i} r_j, minimising the squared
    residuals plus 1e-10 k_0^2 plus 1e-2 sum r_j^2. Written in the curvatures k_i themselves
    (r_j = (k_j - k_{j-1}) / dt, a bijection) the same objective is
    sum_i (v_i dt k_i - dh_i)^2 + 1e-10 k_0^2 + (1e-2 / dt^2) sum_j (k_j - k_{j-1})^2, whose normal
    equations are tridiagonal: the same minimiser, solved in O(M) per plan (Thomas algorithm).
    """
    m = vdt.shape[0]
    mu = CURVATURE_RATE_PENALTY / DT**2
    diag = vdt**2 + mu * 2.0
    diag[0] += INITIAL_CURVATURE_PENALTY - mu
    diag[-1] -= mu
    rhs = vdt * dh
    cp = np.empty_like(vdt)
    dp = np.empty_like(vdt)
    cp[0] = -mu / diag[0]
    dp[0] = rhs[0] / diag[0]
    for i in range(1, m):
        den = diag[i] + mu * cp[i - 1]
        cp[i] = -mu / den
        dp[i] = (rhs[i] + mu * dp[i - 1]) / den
    k = np.empty_like(vdt)
    k[-1] = dp[-1]
    for i in range(m - 2, -1, -1):
        k[i] = dp[i] - cp[i] * k[i + 1]
    return k


def initial_steering(speed: np.ndarray, yaw_rate: np.ndarray) -> np.ndarray:
    """Steering angle consistent with a yaw rate at a speed (kinematic bicycle), 0 below 0.2 m/s."""
    speed = np.asarray(speed, dtype=np.float64)
    yaw_rate = np.asarray(yaw_rate, dtype=np.float64)
    moving = np.abs(speed) > STOPPING_VELOCITY
    steer = np.arctan(EGO_WHEELBASE * yaw_rate / np.where(moving, speed, 1.0))
    return np.clip(np.where(moving, steer, 0.0), -MAX_STEERING, MAX_STEERING)


def _lateral_weights(h_len: int) -> tuple[np.ndarray, dict[str, float]]:
    """Constant weights of the closed-form lateral LQR over a horizon of ``h_len`` steps."""
    j = np.arange(h_len, dtype=np.float64)
    s_after = np.array([j[k + 1 :].sum() for k in range(h_len)])  # S_j = sum_{k > j} k
    c1 = h_len - 1 - j
    c2 = s_after + j * c1
    c3 = j * s_after
    rows = np.stack([np.ones(h_len), j, c1, c2, c3])  # applied to the curvature window
    d1, d2, d3 = j * c1, j * s_after + j**2 * c1, j**2 * s_after
    sums = {
        "k0": float(h_len), "k1": j.sum(), "k2": (j**2).sum(), "c1": c1.sum(), "c2": c2.sum(), "c3": c3.sum(),
        "d1": d1.sum(), "d2": d2.sum(), "d3": d3.sum(),
    }  # fmt: skip
    return rows, sums


_LAT_ROWS, _LAT = _lateral_weights(TRACKING_HORIZON)


def _lateral_command(lat: np.ndarray, head: np.ndarray, steer: np.ndarray, v: np.ndarray, acc: np.ndarray,
                     curv: np.ndarray) -> np.ndarray:  # fmt: skip
    """One-step lateral LQR over the horizon, in closed form.

    nuPlan composes the H Euler steps x_{k+1} = A_k x_k + B u + g_k of the linear time-varying lateral model
    (lateral error, heading error, steering angle) with the velocity profile v_k = v + acc * dt * k and the
    curvature window ``curv`` (H, N, time-major). With that linear velocity profile every entry of the
    composed zero-input response and input response is a polynomial in (v, acc) with constant weights,
    except the curvature terms, which are five constant weighted sums of the curvature window
    (:func:`_window_sums`, computed for every step at once by :func:`track_reference`).
    """
    return _lateral_from_sums(lat, head, steer, v, acc, cols_matmul(_LAT_ROWS, curv))


def _window_sums(curv_prof: np.ndarray, t_len: int) -> np.ndarray:
    """(T - 1, 5, N): the five weighted sums of the curvature window of every tracking step (each window's
    product on its own, as :func:`_lateral_command` computes it step by step)."""
    n_prof = curv_prof.shape[0]
    t = np.arange(t_len - 1)
    ref_idx = np.minimum(t + TRACKING_HORIZON, n_prof - 1)
    rows = np.minimum(t[:, None] + np.arange(TRACKING_HORIZON)[None, :], ref_idx[:, None])  # (T - 1, H)
    windows = np.ascontiguousarray(np.moveaxis(curv_prof[rows], 2, 1))  # (T - 1, N, H)
    return np.moveaxis(np.matmul(_LAT_ROWS, windows[..., None])[..., 0], 1, 2)  # (T - 1, 5, N)


def _lateral_from_sums(lat: np.ndarray, head: np.ndarray, steer: np.ndarray, v: np.ndarray, acc: np.ndarray,
                       sums: np.ndarray) -> np.ndarray:  # fmt: skip
    """:func:`_lateral_command` with the curvature window's five sums given ((5, N))."""
    w = _LAT
    dt, wb = DT, EGO_WHEELBASE
    m0, m1, mc1, mc2, mc3 = sums
    adt = acc * dt
    va = v * acc * dt
    aa = adt * adt
    vv = v * v
    sum_vdt = dt * (v * w["k0"] + adt * w["k1"])
    sum_vw = dt**2 * (vv * w["c1"] + va * w["c2"] + aa * w["c3"])
    sum_vwk = dt**2 * (vv * mc1 + va * mc2 + aa * mc3)
    sum_vk = dt * (v * m0 + adt * m1)
    st_l = steer / wb
    e = lat + head * sum_vdt + st_l * sum_vw - sum_vwk
    he = head + st_l * sum_vdt - sum_vk
    bh = dt**2 / wb * (v * w["k1"] + adt * w["k2"])
    be = dt**3 / wb * (vv * w["d1"] + va * w["d2"] + aa * w["d3"])
    he = _wrap_small(he)
    q0, q1, q2 = Q_LATERAL
    # (a weight of 1 multiplies exactly: skipped)
    qbe = be if q0 == 1.0 else q0 * be
    num = qbe * e + q1 * bh * he
    den = qbe * be + q1 * bh * bh
    if q2 != 0.0:  # the steering-angle cost (0 in nuPlan's tracker: its terms add exact zeros)
        bs = dt * TRACKING_HORIZON
        num = num + q2 * bs * fast_wrap(steer)
        den = den + q2 * bs * bs
    den = den + R_LATERAL
    return -num / den


def _wrap_small(angle: np.ndarray) -> np.ndarray:
    """:func:`fast_wrap`, skipped where every angle is within +-3 rad (where the wrap is exactly the identity)."""
    if angle.size and float(np.max(np.abs(angle))) < 3.0:
        return angle
    return fast_wrap(angle)


def track_reference(
    reference: np.ndarray,
    speed: np.ndarray,
    accel: np.ndarray,
    yaw_rate: np.ndarray,
    steering: np.ndarray | None = None,
    start_pose: np.ndarray | None = None,
    navsim_compat: bool = True,
) -> np.ndarray:
    """Track 10 Hz reference poses with the LQR controller and the kinematic bicycle.

    Everything the 40 steps read that no simulated state changes (the fitted profiles, the reference velocity
    and curvature-window sums of every step, the reference headings' sines and cosines) is computed for all
    steps at once before the loop, so the loop itself is a fixed number of array operations per step,
    whatever the number of plans.

    :param reference: (N, T, 3) world-frame rear-axle reference poses at t = 0, 0.1, ... s
    :param speed: (N,) initial speed
    :param accel: (N,) initial longitudinal acceleration
    :param yaw_rate: (N,) initial yaw rate
    :param steering: (N,) initial steering angle; default :func:`initial_steering`
    :param start_pose: (N, 3) initial pose of the simulated ego; default the reference's first pose
    :param navsim_compat: True for NAVSIM's speed-profile fit (quirk 1), False for nuPlan's
    :return: (N, T, 9) simulated states (see the module docstring for the field order)
    """
    reference = np.asarray(reference, dtype=np.float64)
    n, t_len, _ = reference.shape
    ref_t = np.ascontiguousarray(np.moveaxis(reference, 1, 0))  # (T, N, 3)
    speed = np.broadcast_to(np.asarray(speed, dtype=np.float64), (n,))
    accel = np.broadcast_to(np.asarray(accel, dtype=np.float64), (n,))
    yaw_rate = np.broadcast_to(np.asarray(yaw_rate, dtype=np.float64), (n,))
    steering = initial_steering(speed, yaw_rate) if steering is None else np.broadcast_to(steering, (n,))
    vel_prof, curv_prof = _fit_profiles_t(ref_t, navsim_compat)  # (M, N)
    n_prof = vel_prof.shape[0]
    out = np.zeros((N_STATE_FIELDS, t_len, n))
    start = reference[:, 0] if start_pose is None else np.broadcast_to(np.asarray(start_pose, dtype=np.float64), (n, 3))
    x, y, h = start[:, 0].copy(), start[:, 1].copy(), start[:, 2].copy()
    v, a, yr, st = speed.copy(), accel.copy(), yaw_rate.copy(), np.asarray(steering, dtype=np.float64).copy()
    out[X, 0], out[Y, 0], out[HEADING, 0], out[SPEED, 0] = x, y, h, v
    out[ACCEL, 0], out[YAW_RATE, 0], out[STEER, 0] = a, yr, st
    if t_len < 2:
        return np.ascontiguousarray(np.transpose(out, (2, 1, 0)))
    b_lon = TRACKING_HORIZON * DT
    lon_gain = b_lon * Q_LONGITUDINAL / (b_lon * Q_LONGITUDINAL * b_lon + R_LONGITUDINAL)
    acc_blend = DT / (DT + ACCEL_TIME_CONSTANT)
    st_blend = DT / (DT + STEERING_TIME_CONSTANT)
    # what the steps read that no simulated state changes, for all steps at once
    steps = np.arange(t_len - 1)
    v_ref_all = vel_prof[np.minimum(steps + TRACKING_HORIZON, n_prof - 1)]  # (T - 1, N)
    sums_all = _window_sums(curv_prof, t_len)  # (T - 1, 5, N)
    rx_all, ry_all, rh_all = ref_t[:-1, :, 0], ref_t[:-1, :, 1], ref_t[:-1, :, 2]
    c_all, s_all = np.cos(rh_all), np.sin(rh_all)
    stop_ref_all = v_ref_all <= STOPPING_VELOCITY
    any_stop_ref = stop_ref_all.any(axis=1)
    step_turn = DT / EGO_WHEELBASE
    tan_st = np.tan(st)
    for t in range(t_len - 1):
        v_ref = v_ref_all[t]
        # lateral error -(x - rx) sin + (y - ry) cos, written as one subtraction (the same rounding)
        lat = (y - ry_all[t]) * c_all[t] - (x - rx_all[t]) * s_all[t]
        head = _wrap_small(h - rh_all[t])
        acc_lqr = -lon_gain * (v - v_ref)
        sr_lqr = _lateral_from_sums(lat, head, st, v, acc_lqr, sums_all[t])
        stop = stop_ref_all[t] & (v <= STOPPING_VELOCITY) if any_stop_ref[t] else None
        if stop is not None and stop.any():
            acc_cmd = np.where(stop, -STOPPING_GAIN * (v - v_ref), acc_lqr)
            sr_cmd = np.where(stop, 0.0, sr_lqr)
        else:
            acc_cmd, sr_cmd = acc_lqr, sr_lqr
        # kinematic bicycle with first-order command lags
        o = out[:, t + 1]
        a_new = np.add(a, acc_blend * (acc_cmd - a), out=o[ACCEL])
        sr_upd = np.multiply(st_blend, sr_cmd, out=o[STEER_RATE])  # (steering after the lag - steering) / dt
        x_next = np.add(x, v * np.cos(h) * DT, out=o[X])
        y_next = np.add(y, v * np.sin(h) * DT, out=o[Y])
        h_next = _wrap_small(h + v * tan_st * step_turn)
        o[HEADING] = h_next
        v_next = np.add(v, a_new * DT, out=o[SPEED])
        st_next = np.clip(st + sr_upd * DT, -MAX_STEERING, MAX_STEERING, out=o[STEER])
        tan_st = np.tan(st_next)  # also the next step's
        yr_next = np.divide(v_next * tan_st, EGO_WHEELBASE, out=o[YAW_RATE])
        np.divide(yr_next - yr, DT, out=o[YAW_ACCEL])
        x, y, h, v, a, yr, st = x_next, y_next, h_next, v_next, a_new, yr_next, st_next
    return np.ascontiguousarray(np.transpose(out, (2, 1, 0)))


def track(
    plans_world: np.ndarray,
    start_pose: np.ndarray,
    speed: np.ndarray,
    accel: np.ndarray,
    yaw_rate: np.ndarray,
    steering: np.ndarray | None = None,
    navsim_compat: bool = True,
) -> np.ndarray:
    """Interpolate plans to 10 Hz (t = 0 pose included) and track them.

    :param plans_world: (N, 8, 3) world-frame poses at 0.5 s, ..., 4.0 s
    :param start_pose: (N, 3) or (3,) world-frame pose at t = 0
    :param speed: (N,) initial speed
    :param accel: (N,) initial acceleration
    :param yaw_rate: (N,) initial yaw rate
    :param steering: (N,) initial steering angle (default: derived from yaw rate and speed)
    :param navsim_compat: True for NAVSIM's speed-profile fit (quirk 1), False for nuPlan's
    :return: (N, 41, 9) tracked states
    """
    reference = interpolate_plan(plans_world, start_pose)
    return track_reference(reference, speed, accel, yaw_rate, steering, navsim_compat=navsim_compat)
