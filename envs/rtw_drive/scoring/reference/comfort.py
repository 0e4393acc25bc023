"""Comfort (C), history comfort (HC) and extended comfort (EC) on Savitzky-Golay filtered signals."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

from rtw_drive.scenes.scene import DT, N_PAST, N_STATES, PLAN_STEP, Scene
from rtw_drive.scoring.reference.constants import (
    COMFORT_BOUNDS,
    EC_BOUNDS,
)
from rtw_drive.scoring.reference.tracking import interpolate_plan, past_states, track_poses


@lru_cache(maxsize=64)
def _savgol_matrix(n: int, window: int, order: int, deriv: int) -> np.ndarray:
    """scipy's Savitzky-Golay filter (``interp`` edges) of length-n signals as the (n, n) matrix it is."""
    return savgol_filter(np.eye(n), window_length=min(window, n), polyorder=order, deriv=deriv, delta=DT, axis=0)


def _savgol(y: np.ndarray, window: int, order: int, deriv: int = 0) -> np.ndarray:
    y = np.asarray(y, dtype=np.float64)
    return _savgol_matrix(len(y), window, order, deriv) @ y


def comfort_signals(lon_accel: np.ndarray, lat_accel: np.ndarray, heading: np.ndarray) -> dict[str, np.ndarray]:
    """The six filtered comfort signals (SCORING.md section 3) from raw (T,) accelerations and headings."""
    lon = np.round(_savgol(lon_accel, 8, 2), 8)
    lat = np.round(_savgol(lat_accel, 8, 2), 8)
    mag = np.round(_savgol(np.hypot(lon_accel, lat_accel), 8, 2), 8)
    h = np.unwrap(np.asarray(heading, dtype=np.float64))
    return {
        "lon_accel": lon,
        "lat_accel": lat,
        "jerk": np.round(_savgol(mag, 15, 2, deriv=1), 8),
        "lon_jerk": np.round(_savgol(lon, 15, 2, deriv=1), 8),
        "yaw_rate": np.round(_savgol(h, 5, 2, deriv=1), 8),
        "yaw_accel": np.round(_savgol(h, 5, 3, deriv=2), 8),
    }


def state_comfort_signals(states: np.ndarray) -> dict[str, np.ndarray]:
    """Comfort signals of (T, 6) states (x, y, heading, speed, acceleration, yaw rate)."""
    s = np.asarray(states, dtype=np.float64)
    return comfort_signals(s[:, 4], s[:, 3] * s[:, 5], s[:, 2])


def is_comfortable(signals: dict[str, np.ndarray]) -> bool:
    """True if every comfort signal lies strictly inside its bound at every step."""
    for name, (lo, hi) in COMFORT_BOUNDS.items():
        for value in signals[name]:
            if not lo < value < hi:
                return False
    return True


def history_comfort(scene: Scene, states: np.ndarray) -> float:
    """HC: the comfort test on the 15 past states followed by the 41 given ones."""
    return float(is_comfortable(state_comfort_signals(np.vstack([past_states(scene), states]))))


def extended_comfort(scene: Scene, states: np.ndarray, previous_plan: np.ndarray | None) -> float:
    """EC against the plan made 0.5 s earlier (1 without one)."""
    if previous_plan is None:
        return 1.0
    prev_state = past_states(scene)[N_PAST - 1 - PLAN_STEP]  # t = -0.5 s
    prev_poses = interpolate_plan(scene, previous_plan, start_pose=prev_state[:3])
    prev_states = track_poses(prev_poses, prev_state[3], prev_state[4], prev_state[5])
    cur, prev = state_comfort_signals(states), state_comfort_signals(prev_states)
    n = N_STATES - PLAN_STEP
    for name, bound in EC_BOUNDS.items():
        diff = [cur[name][t] - prev[name][t + PLAN_STEP] for t in range(n)]
        if np.sqrt(np.mean(np.square(diff))) > bound:
            return 0.0
    return 1.0
