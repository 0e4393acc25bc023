"""Tests of the batched LQR tracker and kinematic bicycle (docs/scoring.md section 2)."""

import os
import subprocess
import sys

import numpy as np
import pytest
from rtw_drive.scenes.vehicle import EGO_WHEELBASE
from rtw_drive.scoring import kernels, tracking
from rtw_drive.scoring.geometry import interpolate_plan, wrap_angle
from rtw_drive.scoring.tracking import ACCEL, HEADING, SPEED, STEER, YAW_RATE, X, Y, track, track_reference

DT = 0.1


@pytest.fixture(params=kernels.BACKENDS)
def backend(request):
    """Run a test with the compiled kernels and with the numpy code."""
    previous = kernels.set_backend(request.param)
    yield request.param
    kernels.set_backend(previous)


def _slow_profiles(poses: np.ndarray, navsim_compat: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One plan, written as the matrix least squares (pinv), for comparison: nuPlan's banded difference matrix, or
    with ``navsim_compat`` the matrix NAVSIM's batch tracker ends up with (docs/scoring.md section 5.1, quirk 1)."""
    m = len(poses) - 1
    d = np.diff(poses, axis=0)
    h = poses[:-1, 2]
    a = np.zeros((2 * m, m))
    for i in range(m):
        for j in range(i + 1):
            w = DT if j == 0 else DT**2
            a[2 * i, j] = w * np.cos(h[i])
            a[2 * i + 1, j] = w * np.sin(h[i])
    band = np.zeros((m - 2, m))  # column 0 is the initial speed, column 1 + i the acceleration a_i
    for r in range(m - 2):
        if navsim_compat and r < m - 3:  # quirk 1: the penalty falls on a_0 ... a_{m-4} themselves ...
            band[r, 1 + r] = -1.0
        else:  # ... and on a_{m-2} - a_{m-3}; nuPlan: on every a_{r+1} - a_r
            band[r, 1 + r], band[r, 2 + r] = -1.0, 1.0
    x = np.linalg.pinv(a.T @ a + 1e-4 * band.T @ band) @ a.T @ d[:, :2].reshape(-1)
    vel = x[0] + np.concatenate([[0.0], np.cumsum(x[1:] * DT)])
    dh = wrap_angle(d[:, 2])
    b = np.zeros((m, m))
    for i in range(m):
        b[i, 0] = vel[i] * DT
        b[i, 1 : i + 1] = vel[i] * DT**2
    q = 1e-2 * np.eye(m)
    q[0, 0] = 1e-10
    k = np.linalg.pinv(b.T @ b + q) @ b.T @ dh
    curv = k[0] + np.concatenate([[0.0], np.cumsum(k[1:] * DT)])
    return vel, curv


def _slow_track(
    reference: np.ndarray, v0: float, a0: float, yr0: float, st0: float, navsim_compat: bool = False
) -> np.ndarray:
    """One plan, step by step, with explicit 3x3 matrices as nuPlan's LQRTracker and bicycle model."""
    vel_p, curv_p = _slow_profiles(reference, navsim_compat)
    n_prof = len(vel_p)
    x, y, h, v, a, st, yr = *reference[0], v0, a0, st0, yr0
    rows = [[x, y, h, v, a, yr, st]]
    for t in range(len(reference) - 1):
        ref_idx = min(t + 10, n_prof - 1)
        v_ref = vel_p[ref_idx]
        curv = np.array([curv_p[min(t + k, ref_idx)] for k in range(10)])
        rx, ry, rh = reference[t]
        lat = -(x - rx) * np.sin(rh) + (y - ry) * np.cos(rh)
        state = np.array([lat, wrap_angle(h - rh), st])
        if v_ref <= 0.2 and v <= 0.2:
            acc, sr = -0.5 * (v - v_ref), 0.0
        else:
            acc = -1.0 * 10.0 * (v - v_ref) / (1.0 * 10.0 * 1.0 + 1.0)
            a_tot, b_tot, g_tot = np.eye(3), np.zeros(3), np.zeros(3)
            for k in range(10):
                vk = v + acc * DT * k
                ak = np.eye(3)
                ak[0, 1] = vk * DT
                ak[1, 2] = vk * DT / EGO_WHEELBASE
                gk = np.array([0.0, -vk * curv[k] * DT, 0.0])
                a_tot, b_tot, g_tot = ak @ a_tot, ak @ b_tot + np.array([0, 0, DT]), ak @ g_tot + gk
            z = a_tot @ state + g_tot
            z[1:] = np.arctan2(np.sin(z[1:]), np.cos(z[1:]))
            q = np.diag([1.0, 10.0, 0.0])
            sr = -(b_tot @ q @ z) / (b_tot @ q @ b_tot + 1.0)
        a_new = DT / (DT + 0.2) * (acc - a) + a
        st_upd = DT / (DT + 0.05) * (DT * sr + st - st) + st
        sr_upd = (st_upd - st) / DT
        x, y, h = x + v * np.cos(h) * DT, y + v * np.sin(h) * DT, wrap_angle(h + v * np.tan(st) / EGO_WHEELBASE * DT)
        v = v + a_new * DT
        st = np.clip(st + sr_upd * DT, -np.pi / 3, np.pi / 3)
        yr = v * np.tan(st) / EGO_WHEELBASE
        a = a_new
        rows.append([x, y, h, v, a, yr, st])
    return np.array(rows)


def _arc_plans(speeds, curvatures, accel=0.0):
    t = np.arange(1, 9) * 0.5
    plans = []
    for v, k in zip(speeds, curvatures, strict=True):
        s = v * t + 0.5 * accel * t**2
        if abs(k) < 1e-9:
            plans.append(np.stack([s, np.zeros_like(s), np.zeros_like(s)], -1))
        else:
            plans.append(np.stack([np.sin(k * s) / k, (1 - np.cos(k * s)) / k, k * s], -1))
    return np.array(plans)


@pytest.mark.parametrize("navsim_compat", [True, False])
def test_profiles_match_matrix_least_squares(navsim_compat):
    rng = np.random.default_rng(0)
    plans = _arc_plans([3.0, 8.0, 14.0], [0.0, 0.02, -0.05]) + rng.normal(0, 0.05, (3, 8, 3))
    ref = interpolate_plan(plans, np.zeros(3))
    vel, curv = tracking.fit_profiles(ref, navsim_compat=navsim_compat)
    for i in range(3):
        v_slow, c_slow = _slow_profiles(ref[i], navsim_compat)
        np.testing.assert_allclose(vel[i], v_slow, atol=1e-8)
        np.testing.assert_allclose(curv[i], c_slow, atol=1e-8)


def test_navsim_difference_matrix():
    """Quirk 1: rows 0 ... m - 4 penalise a_i itself, the last row a_{m-2} - a_{m-3}; nuPlan's is banded."""
    m = 6
    navsim = tracking.acceleration_difference_matrix(m, navsim_compat=True)
    nuplan = tracking.acceleration_difference_matrix(m, navsim_compat=False)
    np.testing.assert_array_equal(navsim, [[-1, 0, 0, 0, 0], [0, -1, 0, 0, 0], [0, 0, -1, 0, 0], [0, 0, 0, -1, 1]])
    np.testing.assert_array_equal(nuplan, [[-1, 1, 0, 0, 0], [0, -1, 1, 0, 0], [0, 0, -1, 1, 0], [0, 0, 0, -1, 1]])


def test_quirk_changes_the_tracked_path_of_an_extreme_plan():
    # at 14.5 m/s, a plan creeping backwards and to the left with its heading turned by 2.43 rad (the fixture's
    # worst case): NAVSIM's fit penalises the accelerations themselves, and the tracked paths part by metres
    k = np.arange(1, 9)[:, None]
    plan = np.concatenate([k * np.array([-0.085, 0.073]), np.full((8, 1), 2.43)], axis=1)[None]
    out = {c: track(plan, np.zeros(3), np.full(1, 14.5), np.zeros(1), np.zeros(1), navsim_compat=c)[0] for c in (True, False)}
    assert np.hypot(*(out[True][-1, :2] - out[False][-1, :2])) > 5.0
    # a steady plan at the ego's own speed: the exact fit has no acceleration, both agree
    steady = _arc_plans([15.0], [0.0])
    same = {c: track(steady, np.zeros(3), np.full(1, 15.0), np.zeros(1), np.zeros(1), navsim_compat=c)[0]
            for c in (True, False)}  # fmt: skip
    np.testing.assert_allclose(same[True], same[False], atol=1e-9)


@pytest.mark.parametrize("navsim_compat", [True, False])
def test_batched_equals_step_by_step_reference(navsim_compat, backend):
    rng = np.random.default_rng(1)
    speeds = np.array([0.0, 0.1, 5.0, 12.0, 20.0])
    plans = _arc_plans([0.0, 0.05, 6.0, 10.0, 22.0], [0.0, 0.0, 0.03, -0.02, 0.005], accel=0.3)
    plans = plans + rng.normal(0, 0.1, plans.shape)
    accel = np.array([0.0, 0.0, 0.5, -1.0, 0.2])
    yaw_rate = np.array([0.0, 0.0, 0.1, -0.05, 0.0])
    steer = tracking.initial_steering(speeds, yaw_rate)
    out = track(plans, np.zeros(3), speeds, accel, yaw_rate, navsim_compat=navsim_compat)
    ref = interpolate_plan(plans, np.zeros(3))
    for i in range(len(plans)):
        slow = _slow_track(ref[i], speeds[i], accel[i], yaw_rate[i], steer[i], navsim_compat)
        fields = [X, Y, HEADING, SPEED, ACCEL, YAW_RATE, STEER]
        np.testing.assert_allclose(out[i][:, fields], slow, atol=1e-7)


def test_batched_equals_one_by_one(backend):
    rng = np.random.default_rng(2)
    plans = _arc_plans([4.0, 9.0, 15.0, 0.0], [0.01, -0.03, 0.0, 0.0]) + rng.normal(0, 0.2, (4, 8, 3))
    speeds, accel, yr = np.array([4.0, 9.0, 15.0, 0.0]), np.array([0.0, 1.0, -2.0, 0.0]), np.array([0.0, -0.2, 0.0, 0.0])
    batched = track(plans, np.array([1.0, 2.0, 0.3]), speeds, accel, yr)
    for i in range(len(plans)):
        single = track(plans[i : i + 1], np.array([1.0, 2.0, 0.3]), speeds[i : i + 1], accel[i : i + 1], yr[i : i + 1])
        if backend == "numba":  # plan by plan: the same operations whatever the batch
            np.testing.assert_array_equal(batched[i], single[0])
        else:
            np.testing.assert_allclose(batched[i], single[0], atol=1e-12)


def _random_tracking_inputs(n: int, seed: int) -> tuple:
    """Plans over the range the scorer sees: moving and stopped, straight and turning, feasible and not."""
    rng = np.random.default_rng(seed)
    plans = np.cumsum(rng.uniform(0.0, 3.0, (n, 8, 3)) * [1.0, 0.3, 0.05], axis=1)
    plans[..., 2] = rng.normal(0.0, 0.3, (n, 8))
    speed, accel, yaw_rate = rng.uniform(0.0, 15.0, n), rng.normal(0.0, 1.0, n), rng.normal(0.0, 0.2, n)
    plans[: n // 8] *= 0.01  # (almost) standing still: the stopping controller
    speed[: n // 8] = rng.uniform(0.0, 0.3, n // 8)
    plans[n // 8 : n // 4, :, 2] += np.pi * rng.choice([-1.0, 1.0], (n // 4 - n // 8, 1))  # headings near +-pi
    return plans, rng.normal(0.0, 50.0, (n, 3)), speed, accel, yaw_rate


@pytest.mark.parametrize("navsim_compat", [True, False])
def test_compiled_kernel_matches_numpy(navsim_compat):
    """The compiled tracker and the numpy one agree to the last bits (only sin, cos and tan may round
    differently), states and derived fields alike, over moving, stopped, wrapping and infeasible plans."""
    plans, start, speed, accel, yaw_rate = _random_tracking_inputs(400, 3)
    out = _track_both(plans, start, speed, accel, yaw_rate, navsim_compat=navsim_compat)
    np.testing.assert_allclose(out["numba"], out["numpy"], rtol=1e-9, atol=1e-9)


def _track_both(*args, navsim_compat: bool = True) -> dict[str, np.ndarray]:
    out = {}
    for name in kernels.BACKENDS:
        previous = kernels.set_backend(name)
        try:
            out[name] = track(*args, navsim_compat=navsim_compat)
        finally:
            kernels.set_backend(previous)
    return out


def test_compiled_kernel_is_the_numpy_arithmetic_bit_for_bit_where_trigonometry_is_exact():
    """Straight plans along x with zero headings (sin 0, cos 0 and tan 0 are exact in every C library and in numpy):
    the kernel's additions and products are the numpy code's, in its order, so every value agrees bit for bit on
    any CPU, speeding up, braking, stopping and standing alike."""
    rng = np.random.default_rng(4)
    n = 200
    t = np.arange(1, 9) * 0.5
    v0 = rng.uniform(0.0, 15.0, n)
    acc = rng.uniform(-4.0, 2.0, n)
    x = np.maximum.accumulate(np.maximum(v0[:, None] * t + 0.5 * acc[:, None] * t**2, 0.0), axis=1)
    x[: n // 10] = 0.0  # standing still: the stopping controller
    plans = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=-1)
    out = _track_both(plans, np.zeros(3), v0, acc, np.zeros(n))
    np.testing.assert_array_equal(out["numba"], out["numpy"])
    assert np.ptp(out["numpy"][:, -1, SPEED]) > 5.0  # (the plans do span slow and fast ends)


def test_set_backend_names_the_choices():
    with pytest.raises(ValueError, match=r"backend must be one of \('numba', 'numpy'\), got 'c'"):
        kernels.set_backend("c")
    assert kernels.backend() in kernels.BACKENDS


@pytest.mark.parametrize("curvature", [0.0, 0.02, -0.04])
def test_follows_feasible_plan_closely(curvature):
    v = 10.0
    plan = _arc_plans([v], [curvature])
    yaw_rate = v * curvature
    out = track(plan, np.zeros(3), np.array([v]), np.array([0.0]), np.array([yaw_rate]))[0]
    ref = interpolate_plan(plan, np.zeros(3))[0]
    err = np.hypot(out[:, X] - ref[:, 0], out[:, Y] - ref[:, 1])
    assert err.max() < 0.4  # the 10 Hz reference is made of 0.5 s chords of the arc
    assert np.abs(wrap_angle(out[:, HEADING] - ref[:, 2])).max() < 0.03
    assert np.abs(out[:, SPEED] - v).max() < 0.3


def test_initial_pose_and_state_kept():
    plan = _arc_plans([5.0], [0.0])
    start = np.array([10.0, -3.0, 0.7])
    world = np.stack([start[0] + np.cos(0.7) * plan[..., 0], start[1] + np.sin(0.7) * plan[..., 0], plan[..., 2] + 0.7], -1)
    out = track(world, start, np.array([5.0]), np.array([0.4]), np.array([0.0]))[0]
    np.testing.assert_allclose(out[0, [X, Y, HEADING, SPEED, ACCEL]], [10.0, -3.0, 0.7, 5.0, 0.4])
    assert out.shape == (41, tracking.N_STATE_FIELDS)


def test_stopping_controller_holds_a_stopped_car():
    plan = np.zeros((1, 8, 3))
    out = track(plan, np.zeros(3), np.array([0.0]), np.array([0.0]), np.array([0.0]))[0]
    assert np.abs(out[:, [X, Y]]).max() < 1e-9
    assert np.abs(out[:, SPEED]).max() < 1e-9
    # a slowly creeping car is brought to rest by the proportional stopping controller (gain 0.5)
    out = track(plan, np.zeros(3), np.array([0.15]), np.array([0.0]), np.array([0.0]))[0]
    assert out[-1, SPEED] < 0.15 * 0.5
    assert np.all(np.diff(out[:, SPEED]) <= 1e-12)
    assert np.abs(out[:, YAW_RATE]).max() < 1e-12


def test_infeasible_plan_is_not_followed_exactly():
    # a plan that jumps 5 m sideways within 0.5 s cannot be tracked by the bicycle model
    plan = _arc_plans([10.0], [0.0])
    plan[0, :, 1] = 5.0
    out = track(plan, np.zeros(3), np.array([10.0]), np.array([0.0]), np.array([0.0]))[0]
    assert abs(out[5, Y] - 5.0) > 2.0
    assert np.abs(out[:, STEER]).max() <= np.pi / 3 + 1e-12


def test_track_reference_start_pose_differs_from_reference():
    ref = interpolate_plan(_arc_plans([8.0], [0.0]), np.zeros(3))
    out = track_reference(ref, np.array([8.0]), np.array([0.0]), np.array([0.0]), start_pose=np.array([0.0, 1.0, 0.0]))[0]
    assert out[0, Y] == 1.0
    assert abs(out[-1, Y]) < abs(out[0, Y])  # converges towards the reference


def test_backend_from_the_environment():
    code = "from rtw_drive.scoring import kernels; print(kernels.backend())"
    env = {**os.environ, "RTW_DRIVE_KERNELS": "numpy"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "numpy"
    env["RTW_DRIVE_KERNELS"] = "fortran"
    bad = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert bad.returncode != 0 and "RTW_DRIVE_KERNELS must be one of ('numba', 'numpy'), got 'fortran'" in bad.stderr
