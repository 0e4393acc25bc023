"""Tracking a plan with the LQR controller and the kinematic bicycle, one plan at a time (docs/scoring.md
section 2), and the ego's past states that HC and EC read (section 3).

A tracked trajectory is a (41, 8) array with the columns :data:`X`, :data:`Y`, :data:`HEADING` (rear axle, scene
frame), :data:`SPEED`, :data:`ACCEL` (longitudinal), :data:`STEER`, :data:`YAW_RATE` and :data:`YAW_ACCEL`; the
lateral velocity and acceleration are 0 throughout, as the bicycle keeps them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtw_drive.scenes.scene import Scene
from rtw_drive.scoring.reference.constants import (
    ACCEL_TIME_CONSTANT,
    CURVATURE_RATE_PENALTY,
    DT,
    EGO_WHEELBASE,
    HORIZON,
    INITIAL_CURVATURE_PENALTY,
    JERK_PENALTY,
    LAT_INPUT_COST,
    LAT_STATE_COSTS,
    LON_INPUT_COST,
    LON_STATE_COST,
    MAX_STEERING,
    N_PLAN,
    N_STATES,
    PLAN_STEP,
    STEERING_TIME_CONSTANT,
    STOP_GAIN,
    STOP_SPEED,
    wrap,
)

#: columns of a tracked state row
X, Y, HEADING, SPEED, ACCEL, STEER, YAW_RATE, YAW_ACCEL = range(8)
N_COLUMNS = 8


@dataclass
class InitialState:
    """The ego state a plan is tracked from (rear axle, scene frame)."""

    x: float
    y: float
    heading: float
    speed: float
    acceleration: float
    steering: float = 0.0
    yaw_rate: float = 0.0

    def row(self) -> np.ndarray:
        out = np.zeros(N_COLUMNS)
        out[[X, Y, HEADING, SPEED, ACCEL, STEER, YAW_RATE]] = (
            self.x,
            self.y,
            self.heading,
            self.speed,
            self.acceleration,
            self.steering,
            self.yaw_rate,
        )
        return out


def initial_state(pose, speed: float, acceleration: float, yaw_rate: float, navsim_compat: bool = True) -> InitialState:
    """The state a trajectory is tracked from (section 2). Under ``navsim_compat`` (quirk 3) steering and yaw
    rate start at 0, as NAVSIM's logs carry neither; otherwise the steering the bicycle needs for ``yaw_rate``,
    atan(wheelbase * yaw rate / speed) (0 at or below 0.2 m/s, clipped to pi / 3), and ``yaw_rate`` itself."""
    x, y, h = (float(v) for v in pose)
    if navsim_compat:
        return InitialState(x, y, h, float(speed), float(acceleration))
    steering = 0.0
    if abs(speed) > STOP_SPEED:
        steering = float(np.arctan(EGO_WHEELBASE * yaw_rate / speed))
    steering = float(np.clip(steering, -MAX_STEERING, MAX_STEERING))
    return InitialState(x, y, h, float(speed), float(acceleration), steering, float(yaw_rate))


def reference_poses(start_pose, plan_world: np.ndarray) -> np.ndarray:
    """The start pose followed by the 8 plan poses (world frame), linearly interpolated to 41 poses at 0.1 s,
    the heading along the shorter arc between neighbouring keys."""
    keys = np.vstack([np.asarray(start_pose, dtype=np.float64)[None], np.asarray(plan_world, dtype=np.float64)])
    out = np.zeros((N_STATES, 3))
    for i in range(N_STATES):
        k, r = divmod(i, PLAN_STEP)
        if k == N_PLAN:
            k, r = N_PLAN - 1, PLAN_STEP
        u = r / PLAN_STEP
        a, b = keys[k], keys[k + 1]
        out[i, 0] = a[0] + u * (b[0] - a[0])
        out[i, 1] = a[1] + u * (b[1] - a[1])
        out[i, 2] = wrap(a[2] + u * wrap(b[2] - a[2]))
    return out


def _speed_penalty_matrix(n_accel: int, navsim_compat: bool) -> np.ndarray:
    """Rows penalised by the 1e-4 term, over the unknowns (v0, a_0 ... a_{n-1}).

    nuPlan: the n - 1 successive differences a_{k+1} - a_k. NAVSIM (quirk 1): its banded matrix is filled so that
    rows 0 ... n-3 hold -a_k alone and the last row a_{n-1} - a_{n-2}.
    """
    rows = np.zeros((n_accel - 1, n_accel + 1))
    for k in range(n_accel - 1):
        if navsim_compat and k < n_accel - 2:
            rows[k, 1 + k] = -1.0
        else:
            rows[k, 1 + k], rows[k, 2 + k] = -1.0, 1.0
    return rows


def fit_speed(poses: np.ndarray, navsim_compat: bool = True) -> np.ndarray:
    """Speed profile (40,): least squares on the 40 displacements along the reference headings, unknowns the
    initial speed and 39 accelerations, penalty 1e-4 (section 2, quirk 1)."""
    disp = np.diff(poses[:, :2], axis=0)
    m = len(disp)
    a_mat = np.zeros((2 * m, m))
    for k in range(m):
        c, s = np.cos(poses[k, 2]), np.sin(poses[k, 2])
        a_mat[2 * k, 0], a_mat[2 * k + 1, 0] = c * DT, s * DT
        for j in range(1, k + 1):
            a_mat[2 * k, j], a_mat[2 * k + 1, j] = c * DT**2, s * DT**2
    reg = _speed_penalty_matrix(m - 1, navsim_compat)
    sol = np.linalg.pinv(a_mat.T @ a_mat + JERK_PENALTY * reg.T @ reg) @ a_mat.T @ disp.reshape(-1)
    speed = [sol[0]]
    for a in sol[1:]:
        speed.append(speed[-1] + a * DT)
    return np.array(speed)


def fit_curvature(poses: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Curvature profile (40,) from the 40 heading changes given the speed profile (penalties 1e-2 on the
    curvature rates, 1e-10 on the initial curvature)."""
    dh = np.array([wrap(poses[k + 1, 2] - poses[k, 2]) for k in range(len(poses) - 1)])
    m = len(dh)
    a_mat = np.zeros((m, m))
    for k in range(m):
        a_mat[k, 0] = speed[k] * DT
        for j in range(1, k + 1):
            a_mat[k, j] = speed[k] * DT**2
    q = CURVATURE_RATE_PENALTY * np.eye(m)
    q[0, 0] = INITIAL_CURVATURE_PENALTY
    sol = np.linalg.pinv(a_mat.T @ a_mat + q) @ a_mat.T @ dh
    curvature = [sol[0]]
    for r in sol[1:]:
        curvature.append(curvature[-1] + r * DT)
    return np.array(curvature)


def _controls(state: np.ndarray, ref_pose: np.ndarray, ref_speed: float, curvatures: np.ndarray) -> tuple[float, float]:
    """(acceleration, steering rate): the stopping P controller, or the longitudinal then the lateral one-step LQR."""
    v = state[SPEED]
    if ref_speed <= STOP_SPEED and v <= STOP_SPEED:
        return -STOP_GAIN * (v - ref_speed), 0.0
    b_lon = HORIZON * DT
    accel = -(b_lon * LON_STATE_COST * (v - ref_speed)) / (b_lon * LON_STATE_COST * b_lon + LON_INPUT_COST)
    # lateral error state (lateral error, heading error, steering angle), propagated over the horizon with zero
    # input, and its response to a unit steering rate
    dx, dy = state[X] - ref_pose[0], state[Y] - ref_pose[1]
    e = -dx * np.sin(ref_pose[2]) + dy * np.cos(ref_pose[2])
    he = wrap(state[HEADING] - ref_pose[2])
    st = state[STEER]
    be = bh = bs = 0.0
    for k in range(HORIZON):
        vk = v + accel * DT * k
        e, he = e + vk * DT * he, he + vk * DT / EGO_WHEELBASE * st - vk * curvatures[k] * DT
        be, bh, bs = be + vk * DT * bh, bh + vk * DT / EGO_WHEELBASE * bs, bs + DT
    he, st = wrap(he), wrap(st)
    q_e, q_h, q_s = LAT_STATE_COSTS
    num = q_e * be * e + q_h * bh * he + q_s * bs * st
    den = q_e * be * be + q_h * bh * bh + q_s * bs * bs + LAT_INPUT_COST
    return float(accel), float(-num / den)


def _bicycle_step(state: np.ndarray, accel_cmd: float, steer_rate_cmd: float) -> np.ndarray:
    """One 0.1 s Euler step of the rear-axle kinematic bicycle with first-order actuator lags."""
    accel = state[ACCEL] + DT / (DT + ACCEL_TIME_CONSTANT) * (accel_cmd - state[ACCEL])
    ideal_steer = state[STEER] + DT * steer_rate_cmd
    lagged_steer = state[STEER] + DT / (DT + STEERING_TIME_CONSTANT) * (ideal_steer - state[STEER])
    steer_rate = (lagged_steer - state[STEER]) / DT
    out = np.zeros(N_COLUMNS)
    v, h = state[SPEED], state[HEADING]
    out[X] = state[X] + v * np.cos(h) * DT
    out[Y] = state[Y] + v * np.sin(h) * DT
    out[HEADING] = wrap(h + v * np.tan(state[STEER]) / EGO_WHEELBASE * DT)
    out[SPEED] = v + accel * DT
    out[ACCEL] = accel
    out[STEER] = np.clip(state[STEER] + steer_rate * DT, -MAX_STEERING, MAX_STEERING)
    out[YAW_RATE] = out[SPEED] * np.tan(out[STEER]) / EGO_WHEELBASE
    out[YAW_ACCEL] = (out[YAW_RATE] - state[YAW_RATE]) / DT
    return out


def track(poses: np.ndarray, start: InitialState, navsim_compat: bool = True) -> np.ndarray:
    """Track 41 reference poses from ``start``: (41, 8) states x, y, heading, speed, acceleration, steering,
    yaw rate, yaw acceleration (section 2)."""
    poses = np.asarray(poses, dtype=np.float64)
    speed = fit_speed(poses, navsim_compat)
    curvature = fit_curvature(poses, speed)
    n = len(speed)
    out = np.zeros((N_STATES, N_COLUMNS))
    out[0] = start.row()
    for i in range(N_STATES - 1):
        ref = min(i + HORIZON, n - 1)
        curv = np.full(HORIZON, curvature[ref])
        curv[: ref - i] = curvature[i:ref]
        accel_cmd, rate_cmd = _controls(out[i], poses[i], speed[ref], curv)
        out[i + 1] = _bicycle_step(out[i], accel_cmd, rate_cmd)
    return out


# ---------------------------------------------------------------------------------------------- a scene's ego
def ego_start(scene: Scene, navsim_compat: bool = True) -> InitialState:
    """The state a scene's plans are tracked from: the ego at t = 0."""
    ego = scene.ego
    return initial_state(ego.pose, ego.speed, ego.acceleration, ego.yaw_rate, navsim_compat)


def plan_reference(scene: Scene, plan: np.ndarray) -> np.ndarray:
    """The 41 reference poses (world frame) of an ego-frame plan (8, 3)."""
    return reference_poses(scene.ego.pose, scene.plan_to_world(np.asarray(plan, dtype=np.float64)))


def track_plan(scene: Scene, plan: np.ndarray, navsim_compat: bool = True) -> np.ndarray:
    """(41, 8) tracked states of an ego-frame plan (8, 3) (section 2)."""
    return track(plan_reference(scene, plan), ego_start(scene, navsim_compat), navsim_compat)


def past_speeds(past_poses: np.ndarray, speed: float, recorded: np.ndarray | None = None) -> np.ndarray:
    """(16,) speeds at the past poses (t = -1.5 ... 0 s): the displacement to the next 0.1 s pose along the
    pose's heading / 0.1 s; the last (t = 0) is the ego's own speed (section 3, HC). ``recorded`` speeds, where
    the scene has them, instead."""
    if recorded is not None:
        return np.asarray(recorded, dtype=np.float64).copy()
    p = np.asarray(past_poses, dtype=np.float64)
    out = np.zeros(len(p))
    for i in range(len(p) - 1):
        dx, dy = p[i + 1, 0] - p[i, 0], p[i + 1, 1] - p[i, 1]
        out[i] = (dx * np.cos(p[i, 2]) + dy * np.sin(p[i, 2])) / DT
    out[-1] = speed
    return out


def past_accelerations(
    past_poses: np.ndarray, speed: float, acceleration: float, recorded: np.ndarray | None = None,
    recorded_speeds: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """(16,) accelerations at the past poses: the next speed minus this one / 0.1 s; the last is the ego's own.
    ``recorded`` accelerations, where the scene has them, instead."""
    if recorded is not None:
        return np.asarray(recorded, dtype=np.float64).copy()
    return np.append(np.diff(past_speeds(past_poses, speed, recorded_speeds)) / DT, acceleration)


def previous_plan_states(scene: Scene, previous_plan: np.ndarray, navsim_compat: bool = True) -> np.ndarray:
    """The plan made 0.5 s earlier (8, 3), in the ego frame of t = -0.5 s, tracked from the ego state of that
    time (section 3, EC): the past pose at -0.5 s with its speed and acceleration as HC reads them; steering and
    yaw rate 0 under ``navsim_compat``, else the yaw rate of the next 0.1 s of past headings."""
    past = np.asarray(scene.ego.past_poses, dtype=np.float64)
    k = len(past) - 1 - PLAN_STEP
    rec_v, rec_a = scene.ego.past_speeds, scene.ego.past_accelerations
    speed = past_speeds(past, scene.ego.speed, rec_v)[k]
    accel = past_accelerations(past, scene.ego.speed, scene.ego.acceleration, rec_a, rec_v)[k]
    yaw_rate = wrap(past[k + 1, 2] - past[k, 2]) / DT
    x0, y0, h0 = past[k]
    c, s = np.cos(h0), np.sin(h0)
    p = np.asarray(previous_plan, dtype=np.float64)
    world = np.column_stack([x0 + c * p[:, 0] - s * p[:, 1], y0 + s * p[:, 0] + c * p[:, 1], h0 + p[:, 2]])
    start = initial_state(past[k], speed, accel, yaw_rate, navsim_compat)
    return track(reference_poses(past[k], world), start, navsim_compat)
