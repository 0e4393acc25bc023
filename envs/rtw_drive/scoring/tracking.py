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
from rtw_drive.scoring import kernels
from rtw_drive.scoring.geometry import interpolate_plan_fields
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

# the controller's and the bicycle's constant factors (the numpy steps and the compiled kernel read the same ones)
_B_LON = TRACKING_HORIZON * DT
_NEG_LON_GAIN = -(_B_LON * Q_LONGITUDINAL / (_B_LON * Q_LONGITUDINAL * _B_LON + R_LONGITUDINAL))
_ACC_BLEND = DT / (DT + ACCEL_TIME_CONSTANT)
_ST_BLEND = DT / (DT + STEERING_TIME_CONSTANT)
_STEP_TURN = DT / EGO_WHEELBASE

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
    poses = np.asarray(poses, dtype=np.float64)
    vel_t, curv_t = _fit_profiles_t(np.ascontiguousarray(poses.transpose(2, 1, 0)), navsim_compat)
    return vel_t.T, curv_t.T


def _fit_profiles_t(poses_f: np.ndarray, navsim_compat: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Field-major version: (3, M+1, N) x, y, heading rows -> (M, N) velocity and curvature profiles."""
    velocity, dh = _velocity_and_turns(poses_f, _reference_trig(poses_f), navsim_compat)
    return velocity, _fit_curvature(velocity * DT, dh)


def _reference_trig(poses_f: np.ndarray) -> np.ndarray:
    """(M, 2, N) sine and cosine of the headings of (3, M+1, N) reference poses but the last."""
    sc = np.empty((poses_f.shape[1] - 1, 2, poses_f.shape[2]))
    np.sin(poses_f[2, :-1], out=sc[:, 0])
    np.cos(poses_f[2, :-1], out=sc[:, 1])
    return sc


def _velocity_and_turns(poses_f: np.ndarray, sc: np.ndarray, navsim_compat: bool) -> tuple[np.ndarray, np.ndarray]:
    """The (M, N) velocity profile fitted to (3, M+1, N) reference poses (``sc``: :func:`_reference_trig`) and the
    (M, N) wrapped heading changes the curvature fit reads."""
    proj = np.diff(poses_f[0], axis=0) * sc[:, 1] + np.diff(poses_f[1], axis=0) * sc[:, 0]  # (M, N)
    # (M, N), each plan on its own; C order, so that the fit and the steps read contiguous rows
    velocity = np.ascontiguousarray(cols_matmul(_velocity_fit_matrix(proj.shape[0], navsim_compat), proj))
    return velocity, fast_wrap(np.diff(poses_f[2], axis=0))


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
    """One-step lateral LQR over the horizon, in closed form (the tracker itself calls :func:`_lateral_step`).

    nuPlan composes the H Euler steps x_{k+1} = A_k x_k + B u + g_k of the linear time-varying lateral model
    (lateral error, heading error, steering angle) with the velocity profile v_k = v + acc * dt * k and the
    curvature window ``curv`` (H, N, time-major). With that linear velocity profile every entry of the
    composed zero-input response and input response is a polynomial in (v, acc) with constant weights,
    except the curvature terms, which are five constant weighted sums of the curvature window
    (:func:`_window_sums`, computed for every step at once by :func:`track_reference`).
    """
    weights = _step_weights(len(v))
    weights[:, 2] = cols_matmul(_LAT_ROWS, curv)
    return _lateral_step(lat, head, steer, v, acc, weights)


def _window_sums(curv_prof: np.ndarray, t_len: int) -> np.ndarray:
    """(T - 1, N, 5): the five weighted sums of the curvature window of every tracking step (each window's
    product on its own, as :func:`_lateral_command` computes it step by step). The windows are strided views of
    the profile padded with its last value (a window reaching past the end repeats the last curvature)."""
    pad = np.concatenate([curv_prof, np.repeat(curv_prof[-1:], TRACKING_HORIZON - 1, axis=0)])
    windows = np.lib.stride_tricks.sliding_window_view(pad, TRACKING_HORIZON, axis=0)[: t_len - 1]  # (T - 1, N, H)
    return np.matmul(_LAT_ROWS, windows[..., None])[..., 0]


def _step_weights(n: int) -> np.ndarray:
    """The (5, 3, N) weights of :func:`_lateral_step`, constant rows filled; row 2 of each takes a step's window
    sums (``w[:, 2] = sums.T``). Rows 0-1 multiply (v, acc dt), rows 2-4 (v^2, v acc dt, (acc dt)^2)."""
    w = _LAT
    out = np.empty((5, 3, n))
    out[:, :2] = np.array([[w["k0"], w["k1"]], [w["k1"], w["k2"]], [w["c1"], w["d1"]], [w["c2"], w["d2"]],
                           [w["c3"], w["d3"]]])[:, :, None]  # fmt: skip
    return out


_DT, _WB = DT, EGO_WHEELBASE
#: Factors of the stacked rows of :func:`_lateral_step`: (sum v dt, B_heading, sum v k dt) and
#: (sum v w dt^2, B_lateral, sum v w k dt^2).
_SCALE_A = np.array([_DT, _DT**2 / _WB, _DT])[:, None]
_SCALE_B = np.array([_DT**2, _DT**3 / _WB, _DT**2])[:, None]
_abs, _max = np.abs, np.maximum.reduce
# scalars as 0-d arrays: a numpy operation with one is faster than with a Python float, and exactly the same
_C_DT = np.array(_DT)
_C_WB = np.array(_WB)
_C_R_LAT = np.array(R_LATERAL)
_C_Q1 = np.array(Q_LATERAL[1])


def _lateral_step(lat: np.ndarray, head: np.ndarray, steer: np.ndarray, v: np.ndarray, acc: np.ndarray,
                  weights: np.ndarray) -> np.ndarray:  # fmt: skip
    """:func:`_lateral_command` with the curvature window's sums given, in ``weights`` (:func:`_step_weights`).

    The three sums linear in (v, acc dt) and the three quadratic ones are each computed as one stacked (3, N)
    expression: every entry takes the same operations in the same order as written out term by term.
    """
    adt = acc * _C_DT
    va = v * acc
    va *= _C_DT
    aa = adt * adt
    vv = v * v
    lin = v * weights[0]
    lin += adt * weights[1]
    lin *= _SCALE_A  # sum_vdt = dt (v k0 + adt k1), bh = dt^2 / wb (v k1 + adt k2), sum_vk = dt (v m0 + adt m1)
    quad = vv * weights[2]
    quad += va * weights[3]
    quad += aa * weights[4]
    quad *= _SCALE_B  # sum_vw (dt^2 (v^2 c1 + v a dt c2 + (a dt)^2 c3)), be (dt^3 / wb (...)), sum_vwk (dt^2 (...))
    sum_vdt, bh, sum_vk = lin
    sum_vw, be, sum_vwk = quad
    st_l = steer / _C_WB
    e = head * sum_vdt
    e += lat
    e += st_l * sum_vw
    e -= sum_vwk
    he = st_l * sum_vdt
    he += head
    he -= sum_vk
    he = _wrap_small(he)
    q0, _, q2 = Q_LATERAL
    # (a weight of 1 multiplies exactly: skipped)
    qbe = be if q0 == 1.0 else q0 * be
    q1bh = bh * _C_Q1
    num = qbe * e
    num += q1bh * he
    den = qbe * be
    den += q1bh * bh
    if q2 != 0.0:  # the steering-angle cost (0 in nuPlan's tracker: its terms add exact zeros)
        bs = _DT * TRACKING_HORIZON
        num = num + q2 * bs * fast_wrap(steer)
        den = den + q2 * bs * bs
    den += _C_R_LAT
    num /= den
    return np.negative(num, out=num)


def _wrap_small(angle: np.ndarray) -> np.ndarray:
    """:func:`fast_wrap`, skipped where every angle is within +-3 rad (where the wrap is exactly the identity:
    the floor is 0 there, so the result is the same angle for angle)."""
    if angle.size and _max(_abs(angle), axis=None) < 3.0:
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
    ref_f = np.ascontiguousarray(reference.transpose(2, 1, 0))  # (3, T, N)
    return _track_fields(ref_f, speed, accel, yaw_rate, steering, start_pose, navsim_compat)


def _track_fields(
    ref_f: np.ndarray,
    speed: np.ndarray,
    accel: np.ndarray,
    yaw_rate: np.ndarray,
    steering: np.ndarray | None,
    start_pose: np.ndarray | None,
    navsim_compat: bool,
) -> np.ndarray:
    """:func:`track_reference` of field-major (3, T, N) reference poses. The simulated states are kept
    time-major, (T, 9, N), so that a step reads and writes one contiguous block (x and y as one (2, N) pair),
    and are laid out (N, T, 9) at the end."""
    _, t_len, n = ref_f.shape
    speed = np.broadcast_to(np.asarray(speed, dtype=np.float64), (n,))
    accel = np.broadcast_to(np.asarray(accel, dtype=np.float64), (n,))
    yaw_rate = np.broadcast_to(np.asarray(yaw_rate, dtype=np.float64), (n,))
    steering = initial_steering(speed, yaw_rate) if steering is None else np.broadcast_to(steering, (n,))
    out = np.empty((t_len, N_STATE_FIELDS, n))
    first = out[0]
    first[:] = 0.0
    if start_pose is None:
        first[X : HEADING + 1] = ref_f[:, 0]
    else:
        first[X : HEADING + 1] = np.broadcast_to(np.asarray(start_pose, dtype=np.float64), (n, 3)).T
    first[SPEED], first[ACCEL], first[YAW_RATE], first[STEER] = speed, accel, yaw_rate, steering
    if t_len < 2:
        return _states_layout(out)
    sc_all = _reference_trig(ref_f)  # (T - 1, 2, N): for the velocity fit and the steps' lateral errors
    vel_prof, dh = _velocity_and_turns(ref_f, sc_all, navsim_compat)  # (M, N)
    if kernels.backend() == "numba":
        states = np.empty((n, t_len, N_STATE_FIELDS))
        _track_kernel(ref_f, sc_all, vel_prof, dh, first, _LAT_ROWS, np.empty((5, t_len - 2 + _LAT_ROWS.shape[1])), states)
        return states
    curv_prof = _fit_curvature(vel_prof * DT, dh)
    n_prof = vel_prof.shape[0]
    neg_lon_gain = np.array(_NEG_LON_GAIN)
    acc_blend = np.array(_ACC_BLEND)
    st_blend = np.array(_ST_BLEND)
    step_turn = np.array(_STEP_TURN)
    neg_stop_gain = np.array(-STOPPING_GAIN)
    # what the steps read that no simulated state changes, for all steps at once
    steps = np.arange(t_len - 1)
    v_ref_all = vel_prof[np.minimum(steps + TRACKING_HORIZON, n_prof - 1)]  # (T - 1, N)
    sums_all = _window_sums(curv_prof, t_len)  # (T - 1, N, 5)
    weights = _step_weights(n)
    ref_xy = ref_f[:2]  # (2, T, N)
    rh_all = ref_f[2]
    stop_ref_all = v_ref_all <= STOPPING_VELOCITY
    any_stop_ref = stop_ref_all.any(axis=1).tolist()
    tan_st = np.tan(first[STEER])
    cs = np.empty((2, n))
    for t in range(t_len - 1):
        cur, o = out[t], out[t + 1]
        h, v, a, yr, st = cur[HEADING], cur[SPEED], cur[ACCEL], cur[YAW_RATE], cur[STEER]
        v_ref = v_ref_all[t]
        # lateral error (y - ry) cos - (x - rx) sin, the same operations as written out
        d = cur[X : Y + 1] - ref_xy[:, t]
        d *= sc_all[t]
        lat = np.subtract(d[1], d[0], out=d[0])
        head = _wrap_small(h - rh_all[t])
        acc_lqr = v - v_ref
        acc_lqr *= neg_lon_gain
        weights[:, 2] = sums_all[t].T
        sr_lqr = _lateral_step(lat, head, st, v, acc_lqr, weights)
        stop = stop_ref_all[t] & (v <= STOPPING_VELOCITY) if any_stop_ref[t] else None
        if stop is not None and stop.any():
            acc_cmd = np.where(stop, neg_stop_gain * (v - v_ref), acc_lqr)
            sr_cmd = np.where(stop, 0.0, sr_lqr)
        else:
            acc_cmd, sr_cmd = acc_lqr, sr_lqr
        # kinematic bicycle with first-order command lags
        lag = acc_cmd - a
        lag *= acc_blend
        a_new = np.add(a, lag, out=o[ACCEL])
        sr_upd = np.multiply(st_blend, sr_cmd, out=o[STEER_RATE])  # (steering after the lag - steering) / dt
        np.cos(h, out=cs[0])
        np.sin(h, out=cs[1])
        cs *= v
        cs *= _C_DT
        np.add(cur[X : Y + 1], cs, out=o[X : Y + 1])
        turn = v * tan_st
        turn *= step_turn
        turn += h
        o[HEADING] = _wrap_small(turn)
        step_v = a_new * _C_DT
        v_next = np.add(v, step_v, out=o[SPEED])
        step_st = sr_upd * _C_DT
        step_st += st
        st_next = _clip(step_st, -MAX_STEERING, MAX_STEERING, out=o[STEER])
        tan_st = np.tan(st_next)  # also the next step's
        yr_next = np.multiply(v_next, tan_st, out=o[YAW_RATE])
        yr_next /= _C_WB
        yaw_acc = np.subtract(yr_next, yr, out=o[YAW_ACCEL])
        yaw_acc /= _C_DT
    return _states_layout(out)


def _states_layout(out: np.ndarray) -> np.ndarray:
    """(T, 9, N) time-major states -> (N, T, 9) (block by block for large N: a strided copy of the whole array at
    once is several times slower)."""
    t_len, f, n = out.shape
    if n < 256:
        return np.ascontiguousarray(out.transpose(2, 0, 1))
    states = np.empty((n, t_len, f))
    for t in range(t_len):
        states[:, t] = out[t].T
    return states


_clip = np._core.umath.clip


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
    return _track_fields(interpolate_plan_fields(plans_world, start_pose), speed, accel, yaw_rate, steering, None,
                         navsim_compat)  # fmt: skip


# Python floats of the kernel (numba reads module globals as compile-time constants); each the same value as the
# numpy code's constant it replaces
_K_MU = CURVATURE_RATE_PENALTY / DT**2
_K_MU2 = _K_MU * 2.0
_K_FIRST = INITIAL_CURVATURE_PENALTY - _K_MU
_K_A0, _K_A1, _K_A2 = (float(v) for v in _SCALE_A[:, 0])
_K_B0, _K_B1, _K_B2 = (float(v) for v in _SCALE_B[:, 0])
_K_W = tuple(float(_LAT[k]) for k in ("k0", "k1", "k2", "c1", "c2", "c3", "d1", "d2", "d3"))
_K_Q1 = float(Q_LATERAL[1])
_K_MAX_STEER = float(MAX_STEERING)
_k_wrap = kernels.wrap_angle
assert Q_LATERAL[0] == 1.0 and Q_LATERAL[2] == 0.0, "the kernel writes out nuPlan's lateral costs (1, 10, 0)"


@kernels.jit
def _track_kernel(ref_f, sc, velocity, dh, first, lat_rows, work, out):  # pragma: no cover - compiled (tested against numpy)
    """The closed loop of :func:`_track_fields`, plan by plan: the curvature fit (:func:`_fit_curvature`), the
    window sums (:func:`_window_sums`) and the 40 steps, each operation as the numpy code writes it.

    :param ref_f: (3, T, N) reference x, y, heading
    :param sc: (T - 1, 2, N) sine and cosine of the reference headings
    :param velocity: (M, N) fitted velocity profile (M = T - 1)
    :param dh: (M, N) wrapped reference heading differences
    :param first: (9, N) initial states
    :param lat_rows: (5, H) the curvature-window weights (``_LAT_ROWS``)
    :param work: (5, M + H - 1) scratch (the kernel allocates nothing)
    :param out: (N, T, 9) output states
    """
    m, n = velocity.shape
    t_len = m + 1
    hor = lat_rows.shape[1]
    k0, k1, k2, c1, c2, c3, d1, d2, d3 = _K_W
    vdt, dhi, cp, dp, curv = work[0], work[1], work[2], work[3], work[4]  # the first M entries of the first four
    for i in range(n):
        # curvature fit (Thomas algorithm), then padded with its last value for the windows
        for j in range(m):
            vdt[j] = velocity[j, i] * DT
            dhi[j] = dh[j, i]
        diag = vdt[0] * vdt[0] + _K_MU2 + _K_FIRST
        if m == 1:
            diag = diag - _K_MU
        cp[0] = -_K_MU / diag
        dp[0] = (vdt[0] * dhi[0]) / diag
        for j in range(1, m):
            diag = vdt[j] * vdt[j] + _K_MU2
            if j == m - 1:
                diag = diag - _K_MU
            den = diag + _K_MU * cp[j - 1]
            cp[j] = -_K_MU / den
            dp[j] = (vdt[j] * dhi[j] + _K_MU * dp[j - 1]) / den
        curv[m - 1] = dp[m - 1]
        for j in range(m - 2, -1, -1):
            curv[j] = dp[j] - cp[j] * curv[j + 1]
        for j in range(m, m + hor - 1):
            curv[j] = curv[m - 1]
        x, y, h = first[0, i], first[1, i], first[2, i]
        v, a, yr, st = first[3, i], first[4, i], first[5, i], first[6, i]
        o = out[i]
        for f in range(9):
            o[0, f] = first[f, i]
        tan_st = np.tan(st)
        for t in range(t_len - 1):
            v_ref = velocity[min(t + hor, m - 1), i]
            # the five weighted sums of the curvature window (each summed in window order, as five chains)
            s0 = s1 = s2 = s3 = s4 = 0.0
            for j in range(hor):
                c = curv[t + j]
                s0 += lat_rows[0, j] * c
                s1 += lat_rows[1, j] * c
                s2 += lat_rows[2, j] * c
                s3 += lat_rows[3, j] * c
                s4 += lat_rows[4, j] * c
            lat = (y - ref_f[1, t, i]) * sc[t, 1, i] - (x - ref_f[0, t, i]) * sc[t, 0, i]
            head = _k_wrap(h - ref_f[2, t, i])
            acc_cmd = (v - v_ref) * _NEG_LON_GAIN
            # the lateral one-step LQR (_lateral_step)
            adt = acc_cmd * DT
            va = (v * acc_cmd) * DT
            aa = adt * adt
            vv = v * v
            sum_vdt = (v * k0 + adt * k1) * _K_A0
            bh = (v * k1 + adt * k2) * _K_A1
            sum_vk = (v * s0 + adt * s1) * _K_A2
            sum_vw = (vv * c1 + va * c2 + aa * c3) * _K_B0
            be = (vv * d1 + va * d2 + aa * d3) * _K_B1
            sum_vwk = (vv * s2 + va * s3 + aa * s4) * _K_B2
            st_l = st / EGO_WHEELBASE
            e = head * sum_vdt + lat + st_l * sum_vw - sum_vwk
            he = _k_wrap(st_l * sum_vdt + head - sum_vk)
            q1bh = bh * _K_Q1
            sr_cmd = -((be * e + q1bh * he) / (be * be + q1bh * bh + R_LATERAL))
            if v_ref <= STOPPING_VELOCITY and v <= STOPPING_VELOCITY:
                acc_cmd = -STOPPING_GAIN * (v - v_ref)
                sr_cmd = 0.0
            # kinematic bicycle with first-order command lags
            a_new = a + (acc_cmd - a) * _ACC_BLEND
            sr_upd = _ST_BLEND * sr_cmd
            x_new = x + (np.cos(h) * v) * DT
            y_new = y + (np.sin(h) * v) * DT
            h_new = _k_wrap((v * tan_st) * _STEP_TURN + h)
            v_new = v + a_new * DT
            st_new = min(max(sr_upd * DT + st, -_K_MAX_STEER), _K_MAX_STEER)
            tan_st = np.tan(st_new)
            yr_new = (v_new * tan_st) / EGO_WHEELBASE
            row = o[t + 1]
            row[0], row[1], row[2], row[3], row[4] = x_new, y_new, h_new, v_new, a_new
            row[5], row[6], row[7], row[8] = yr_new, st_new, sr_upd, (yr_new - yr) / DT
            x, y, h, v, a, yr, st = x_new, y_new, h_new, v_new, a_new, yr_new, st_new
