"""Section 2 of SCORING.md, one plan at a time: the plan's interpolation to 41 poses, the fitted velocity and
curvature profiles, the scalar LQR and kinematic bicycle; the human's and the past states.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.scene import DT, N_PAST, N_PLAN, N_STATES, PLAN_STEP, Scene
from rtw_drive.scenes.vehicle import EGO_WHEELBASE
from rtw_drive.scoring.reference.constants import (
    CURVATURE_RATE_PENALTY,
    HORIZON,
    INITIAL_CURVATURE_PENALTY,
    JERK_PENALTY,
    MAX_STEER,
    Q_LAT,
    Q_LON,
    R_LAT,
    R_LON,
    STOP_GAIN,
    STOP_VELOCITY,
    TAU_ACCEL,
    TAU_STEER,
    _wrap,
)


def interpolate_plan(scene: Scene, plan: np.ndarray, start_pose: np.ndarray | None = None) -> np.ndarray:
    """(41, 3) world poses: ``start_pose`` (default the ego pose) at t = 0 then the plan, linearly interpolated."""
    start = scene.ego.pose if start_pose is None else np.asarray(start_pose, dtype=np.float64)
    x0, y0, h0 = start
    c, s = np.cos(h0), np.sin(h0)
    keys = [(float(x0), float(y0), float(h0))]
    for px, py, ph in np.asarray(plan, dtype=np.float64):
        keys.append((x0 + c * px - s * py, y0 + s * px + c * py, h0 + ph))
    keys_arr = np.array(keys)
    heads = np.unwrap(keys_arr[:, 2])
    out = np.zeros((N_STATES, 3))
    for i in range(N_STATES):
        k, r = divmod(i, PLAN_STEP)
        if k >= N_PLAN:
            k, r = N_PLAN - 1, PLAN_STEP
        u = r / PLAN_STEP
        out[i, 0] = keys_arr[k, 0] + u * (keys_arr[k + 1, 0] - keys_arr[k, 0])
        out[i, 1] = keys_arr[k, 1] + u * (keys_arr[k + 1, 1] - keys_arr[k, 1])
        out[i, 2] = _wrap(heads[k] + u * (heads[k + 1] - heads[k]))
    return out


def _fit_velocity(poses: np.ndarray) -> np.ndarray:
    """Velocity profile (n-1,) fitted to displacements of n poses (least squares, jerk penalty)."""
    disp = np.diff(poses[:, :2], axis=0)
    m = len(disp)
    heads = poses[:-1, 2]
    # unknowns: v0, a_0 ... a_{m-2}; displacement_k = dt * (v0 + dt * sum_{j<k} a_j) * (cos h_k, sin h_k)
    a_mat = np.zeros((2 * m, m))
    y = disp.reshape(-1)
    for k in range(m):
        for row, f in ((2 * k, np.cos(heads[k])), (2 * k + 1, np.sin(heads[k]))):
            a_mat[row, 0] = f * DT
            for j in range(1, k + 1):
                a_mat[row, j] = f * DT**2
    reg = np.zeros((m - 2, m))
    for k in range(m - 2):
        reg[k, k + 1], reg[k, k + 2] = -1.0, 1.0
    sol = np.linalg.pinv(a_mat.T @ a_mat + JERK_PENALTY * reg.T @ reg) @ a_mat.T @ y
    v = [sol[0]]
    for a in sol[1:]:
        v.append(v[-1] + a * DT)
    return np.array(v)


def _fit_curvature(poses: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Curvature profile (n-1,) fitted to heading displacements given the velocity profile."""
    dh = np.array([_wrap(b - a) for a, b in zip(poses[:-1, 2], poses[1:, 2], strict=True)])
    m = len(dh)
    a_mat = np.zeros((m, m))
    # heading displacement_k = dt * v_k * (kappa0 + dt * sum_{j<k} kappa_rate_j)
    for k in range(m):
        a_mat[k, 0] = velocity[k] * DT
        for j in range(1, k + 1):
            a_mat[k, j] = velocity[k] * DT**2
    q = CURVATURE_RATE_PENALTY * np.eye(m)
    q[0, 0] = INITIAL_CURVATURE_PENALTY
    sol = np.linalg.pinv(a_mat.T @ a_mat + q) @ a_mat.T @ dh
    kappa = [sol[0]]
    for r in sol[1:]:
        kappa.append(kappa[-1] + r * DT)
    return np.array(kappa)


def _lqr_commands(state: dict, ref_pose: np.ndarray, v_ref: float, curvatures: np.ndarray) -> tuple[float, float]:
    """(acceleration, steering rate) from the stopping P controller or the two one-step LQRs."""
    v = state["v"]
    if v_ref <= STOP_VELOCITY and v <= STOP_VELOCITY:
        return -STOP_GAIN * (v - v_ref), 0.0
    b_lon = HORIZON * DT
    accel = -(b_lon * Q_LON * (v - v_ref)) / (b_lon * Q_LON * b_lon + R_LON)
    dx, dy = state["x"] - ref_pose[0], state["y"] - ref_pose[1]
    # lateral state (lateral error, heading error, steering angle) with zero input, and the response to a
    # unit steering rate, propagated over the horizon with x_{k+1} = A_k x_k (+ B u + g_k):
    # A_k = [[1, v_k dt, 0], [0, 1, v_k dt / L], [0, 0, 1]], B = [0, 0, dt], g_k = [0, -v_k kappa_k dt, 0]
    e = -dx * np.sin(ref_pose[2]) + dy * np.cos(ref_pose[2])
    he = _wrap(state["h"] - ref_pose[2])
    st = state["steer"]
    be, bh, bs = 0.0, 0.0, 0.0
    for k in range(HORIZON):
        vk = v + accel * DT * k
        e, he = e + vk * DT * he, he + vk * DT / EGO_WHEELBASE * st - vk * float(curvatures[k]) * DT
        be, bh, bs = be + vk * DT * bh, bh + vk * DT / EGO_WHEELBASE * bs, bs + DT
    he, st = _wrap(he), _wrap(st)
    q = np.diag(Q_LAT)
    num = q[0] * be * e + q[1] * bh * he + q[2] * bs * st
    den = q[0] * be * be + q[1] * bh * bh + q[2] * bs * bs + R_LAT
    return float(accel), float(-num / den)


def track_poses(
    poses: np.ndarray, speed: float, accel: float, yaw_rate: float = 0.0, start_pose: np.ndarray | None = None
) -> np.ndarray:
    """Track 41 world reference poses with the LQR + kinematic bicycle of SCORING.md section 2, starting
    from ``start_pose`` (default ``poses[0]``).

    The initial steering angle is the one the kinematic bicycle needs for ``yaw_rate`` at ``speed``
    (``atan(wheelbase * yaw_rate / speed)``, 0 at or below 0.2 m/s), clipped to the steering limit.

    :return: (41, 6) states x, y, heading, speed, longitudinal acceleration, yaw rate (rear axle)
    """
    velocity = _fit_velocity(poses)
    curvature = _fit_curvature(poses, velocity)
    n_prof = len(velocity)
    steer0 = 0.0
    if abs(speed) > STOP_VELOCITY:
        steer0 = float(np.clip(np.arctan(EGO_WHEELBASE * yaw_rate / speed), -MAX_STEER, MAX_STEER))
    x0, y0, h0 = poses[0] if start_pose is None else start_pose
    st = {"x": float(x0), "y": float(y0), "h": float(h0), "v": float(speed), "a": float(accel), "steer": steer0}
    out = np.zeros((N_STATES, 6))
    out[0] = [st["x"], st["y"], st["h"], st["v"], st["a"], float(yaw_rate)]
    for i in range(N_STATES - 1):
        ref_idx = min(i + HORIZON, n_prof - 1)
        curv = np.full(HORIZON, curvature[ref_idx])
        curv[: ref_idx - i] = curvature[i:ref_idx]
        a_cmd, rate_cmd = _lqr_commands(st, poses[i], velocity[ref_idx], curv)
        # first-order lags, then Euler step of the kinematic bicycle
        a_new = st["a"] + DT / (DT + TAU_ACCEL) * (a_cmd - st["a"])
        ideal_steer = st["steer"] + DT * rate_cmd
        steer_lag = st["steer"] + DT / (DT + TAU_STEER) * (ideal_steer - st["steer"])
        steer_rate = (steer_lag - st["steer"]) / DT
        yaw_dot = st["v"] * np.tan(st["steer"]) / EGO_WHEELBASE
        nx = st["x"] + st["v"] * np.cos(st["h"]) * DT
        ny = st["y"] + st["v"] * np.sin(st["h"]) * DT
        nh = _wrap(st["h"] + yaw_dot * DT)
        nv = st["v"] + a_new * DT
        nsteer = float(np.clip(st["steer"] + steer_rate * DT, -MAX_STEER, MAX_STEER))
        st = {"x": nx, "y": ny, "h": nh, "v": nv, "a": a_new, "steer": nsteer}
        out[i + 1] = [nx, ny, nh, nv, a_new, nv * np.tan(nsteer) / EGO_WHEELBASE]
    return out


def track_plan(scene: Scene, plan: np.ndarray) -> np.ndarray:
    """(41, 6) tracked states of an ego-frame plan (8, 3): x, y, heading, speed, acceleration, yaw rate."""
    return track_poses(interpolate_plan(scene, plan), scene.ego.speed, scene.ego.acceleration, scene.ego.yaw_rate)


def human_states_full(human_states: np.ndarray) -> np.ndarray:
    """(41, 6) states from (41, 4) ``x, y, heading, speed``: acceleration and yaw rate by ``np.gradient``."""
    hs = np.asarray(human_states, dtype=np.float64)
    return np.column_stack([hs[:, :4], np.gradient(hs[:, 3], DT), np.gradient(np.unwrap(hs[:, 2]), DT)])


def past_states(scene: Scene) -> np.ndarray:
    """(15, 6) past states at t = -1.5 ... -0.1 s from forward differences of ``scene.ego.past_poses``."""
    past = np.asarray(scene.ego.past_poses, dtype=np.float64)
    out = np.zeros((N_PAST - 1, 6))
    heads = np.unwrap(past[:, 2])
    speeds = []
    for i in range(N_PAST - 1):
        dx, dy = past[i + 1, 0] - past[i, 0], past[i + 1, 1] - past[i, 1]
        speeds.append((dx * np.cos(past[i, 2]) + dy * np.sin(past[i, 2])) / DT)
    speeds.append(float(scene.ego.speed))
    for i in range(N_PAST - 1):
        out[i] = [
            past[i, 0],
            past[i, 1],
            past[i, 2],
            speeds[i],
            (speeds[i + 1] - speeds[i]) / DT,
            (heads[i + 1] - heads[i]) / DT,
        ]
    return out
