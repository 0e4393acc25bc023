"""C (NAVSIM v1.1), C2 (NAVSIM v2 / nuPlan, inside HC), HC and EC (docs/scoring.md section 3).

All signals go through scipy's Savitzky-Golay filter ("interp" edges; a window longer than the signal is cut to
its length) and are rounded to 8 decimals, as NAVSIM does; derivatives use the mean spacing of the time stamps.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from rtw_drive.scoring.reference.constants import (
    CENTER_OFFSET,
    COMFORT_BOUNDS,
    DT,
    EC_BOUNDS,
    HISTORY_KEYFRAMES,
    N_HISTORY,
    PLAN_STEP,
    unwrap,
    wrap,
)
from rtw_drive.scoring.reference.tracking import (
    ACCEL,
    HEADING,
    N_COLUMNS,
    SPEED,
    YAW_ACCEL,
    YAW_RATE,
    X,
    Y,
    past_accelerations,
    past_speeds,
)

DECIMALS = 8


def _smooth(signal: np.ndarray, window: int, order: int, deriv: int = 0) -> np.ndarray:
    """Savitzky-Golay filtered ``signal`` (its ``deriv``-th derivative), rounded to 8 decimals."""
    y = np.asarray(signal, dtype=np.float64)
    n = len(y)
    spacing = float(np.mean(np.diff(np.arange(n, dtype=np.float64) * DT)))
    out = savgol_filter(y, window_length=min(window, n), polyorder=order, deriv=deriv, delta=spacing)
    return np.round(out, DECIMALS)


def _flags(signals: dict[str, np.ndarray]) -> list[bool]:
    """Each of the six checks: every value strictly inside its bounds (NAVSIM's order of the checks)."""
    return [bool(np.all((signals[k] > lo) & (signals[k] < hi))) for k, (lo, hi) in COMFORT_BOUNDS.items()]


def comfort_signals(lon_accel: np.ndarray, lat_accel: np.ndarray, heading: np.ndarray) -> dict[str, np.ndarray]:
    """The six filtered signals of NAVSIM v1.1's comfort test from raw (T,) longitudinal and lateral
    accelerations and headings.

    The accelerations use one window over the whole sequence (41 states), order 2; the jerks are the
    derivative (window 41, order 2) of the acceleration magnitude resp. the longitudinal acceleration smoothed
    with window 8; yaw rate and yaw acceleration are derivatives of the unwrapped heading with window 5 (orders
    2 and 3: NAVSIM's whole-sequence window never reaches these two filters).
    """
    ax = np.asarray(lon_accel, dtype=np.float64)
    ay = np.asarray(lat_accel, dtype=np.float64)
    h = unwrap(heading)
    n = len(ax)
    return {
        "lon_accel": _smooth(ax, n, 2),
        "lat_accel": _smooth(ay, n, 2),
        "jerk": _smooth(_smooth(np.hypot(ax, ay), 8, 2), n, 2, deriv=1),
        "lon_jerk": _smooth(_smooth(ax, 8, 2), n, 2, deriv=1),
        "yaw_accel": _smooth(h, 5, 3, deriv=2),
        "yaw_rate": _smooth(h, 5, 2, deriv=1),
    }


def is_comfortable(signals: dict[str, np.ndarray]) -> bool:
    """True if all six checks hold on filtered signals."""
    return all(_flags(signals))


def comfort_signals_v1(states: np.ndarray) -> dict[str, np.ndarray]:
    """v1.1's signals of (T, 8) tracked states: the acceleration state, a lateral acceleration of 0 (the
    bicycle's lateral acceleration state; the logged one at t = 0 is 0 here too) and the heading."""
    return comfort_signals(states[:, ACCEL], np.zeros(len(states)), states[:, HEADING])


def comfort_flags_v1(states: np.ndarray) -> list[bool]:
    """The six v1.1 checks (lon_accel, lat_accel, jerk, lon_jerk, yaw_accel, yaw_rate)."""
    return _flags(comfort_signals_v1(states))


def comfort_signals_v2(states: np.ndarray) -> dict[str, np.ndarray]:
    """The six filtered signals of C2 (NAVSIM v2 / nuPlan) on (T, 8) states: the accelerations with window 8
    and the jerks with window 15 (order 2); the longitudinal acceleration is taken at the box centre,
    a_x + 1.461 (w^2 + w'); the lateral one (0) is not shifted and the jerk magnitude uses the rear-axle
    (a_x, a_y)."""
    ax = states[:, ACCEL]
    ay = np.zeros(len(states))
    ax_center = ax + CENTER_OFFSET * (states[:, YAW_RATE] ** 2 + states[:, YAW_ACCEL])
    heading = unwrap(states[:, HEADING])
    return {
        "lon_accel": _smooth(ax_center, 8, 2),
        "lat_accel": _smooth(ay, 8, 2),
        "jerk": _smooth(_smooth(np.hypot(ax, ay), 8, 2), 15, 2, deriv=1),
        "lon_jerk": _smooth(_smooth(ax_center, 8, 2), 15, 2, deriv=1),
        "yaw_accel": _smooth(heading, 5, 3, deriv=2),
        "yaw_rate": _smooth(heading, 5, 2, deriv=1),
    }


def comfort_flags_v2(states: np.ndarray) -> list[bool]:
    """The six C2 checks, in the order of :data:`~rtw_drive.scoring.reference.constants.COMFORT_BOUNDS`."""
    return _flags(comfort_signals_v2(states))


def comfort(states: np.ndarray) -> float:
    """C (PDMS): 1 only if all six v1.1 checks hold."""
    return float(all(comfort_flags_v1(states)))


def history_states(
    past_poses: np.ndarray, speed: float, acceleration: float, speeds: np.ndarray | None = None,
    accelerations: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """The 14 past states of HC at t = -1.5 ... -0.2 s, as (14, 8) rows: NAVSIM's 2 Hz history (the past poses
    at -1.5, -1.0, -0.5 and 0 s with their speed and acceleration) interpolated linearly, the heading along the
    shorter arc; steering, yaw rate and yaw acceleration 0. Recorded ``speeds`` / ``accelerations`` (16,), where
    the scene has them, instead of those derived from the poses."""
    p = np.asarray(past_poses, dtype=np.float64)
    v = past_speeds(p, speed, speeds)
    a = past_accelerations(p, speed, acceleration, accelerations, speeds)
    keys = list(HISTORY_KEYFRAMES)
    out = np.zeros((N_HISTORY, N_COLUMNS))
    for j in range(N_HISTORY):
        k, r = divmod(j, PLAN_STEP)
        u = r / PLAN_STEP
        i0, i1 = keys[k], keys[k + 1]
        out[j, X] = p[i0, 0] + u * (p[i1, 0] - p[i0, 0])
        out[j, Y] = p[i0, 1] + u * (p[i1, 1] - p[i0, 1])
        out[j, HEADING] = wrap(p[i0, 2] + u * wrap(p[i1, 2] - p[i0, 2]))
        out[j, SPEED] = v[i0] + u * (v[i1] - v[i0])
        out[j, ACCEL] = a[i0] + u * (a[i1] - a[i0])
    return out


def history_comfort(states: np.ndarray, history: np.ndarray | None) -> float:
    """HC: C2 on the 14 past states followed by the 41 tracked ones, taken as evenly spaced at 0.1 s; 1 without
    a history."""
    if history is None:
        return 1.0
    return float(all(comfort_flags_v2(np.vstack([history, states]))))


def extended_comfort_features(states: np.ndarray) -> dict[str, np.ndarray]:
    """EC's four features of a state sequence: acceleration magnitude (window 8), its derivative (window 15),
    yaw rate and yaw acceleration of the unwrapped heading (window 5, order 2 both)."""
    mag = np.hypot(states[:, ACCEL], 0.0)
    heading = unwrap(states[:, HEADING])
    smoothed = _smooth(mag, 8, 2)
    return {
        "acceleration": smoothed,
        "jerk": _smooth(smoothed, 15, 2, deriv=1),
        "yaw_rate": _smooth(heading, 5, 2, deriv=1),
        "yaw_accel": _smooth(heading, 5, 2, deriv=2),
    }


def extended_comfort(states: np.ndarray, previous_states: np.ndarray) -> float:
    """EC: this plan's states at 0 ... 3.5 s against the earlier plan's at 0.5 ... 4.0 s (the same times), each
    36-state sequence filtered on its own; 1 only if the RMS of every feature difference is within its bound."""
    cur = extended_comfort_features(states[: len(states) - PLAN_STEP])
    prev = extended_comfort_features(previous_states[PLAN_STEP:])
    for key, bound in EC_BOUNDS.items():
        if np.sqrt(np.mean((cur[key] - prev[key]) ** 2)) > bound:
            return 0.0
    return 1.0
