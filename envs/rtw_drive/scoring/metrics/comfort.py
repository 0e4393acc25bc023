"""C (comfort) and HC (history comfort), SCORING.md section 3.

C is 1 only if at every step all six hold (strict bounds): longitudinal acceleration in (-4.05, 2.40);
|lateral acceleration| < 4.89; |jerk| < 8.37 (derivative of the acceleration magnitude); |longitudinal
jerk| < 4.13; |yaw rate| < 0.95; |yaw acceleration| < 1.93. As in NAVSIM's ``pdm_comfort_metrics``:
accelerations are smoothed with a Savitzky-Golay filter (window 8 states, order 2, scipy's ``interp``
edges); jerks are the order-2, window-15 Savitzky-Golay derivative of the smoothed accelerations; the yaw
rate and yaw acceleration are Savitzky-Golay derivatives (window 5; order 2 resp. 3) of the unwrapped
heading; accelerations and jerks are rounded to 8 decimals. Windows longer than the sequence are cut to
its length (and to an odd length for derivatives where needed).

Inputs: the longitudinal acceleration is the tracked state's; the lateral acceleration is
speed * yaw rate (the kinematic bicycle has no lateral slip, so this is the centripetal acceleration of
the rear axle; NAVSIM reads a lateral acceleration state that its bicycle model keeps at 0).

HC runs the same test on the ego's past 1.5 s (15 past states) prepended to the 41 tracked states. The
past speed, acceleration and yaw rate come from finite differences of ``scene.ego.past_poses`` (speed:
displacement projected on the heading per 0.1 s); 1 where there is no history.

All filters are linear, so each is one cached (T, T) matrix applied to every plan at once.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

DT = 0.1
MIN_LON_ACCEL, MAX_LON_ACCEL = -4.05, 2.40
MAX_LAT_ACCEL = 4.89
MAX_JERK = 8.37
MAX_LON_JERK = 4.13
MAX_YAW_RATE = 0.95
MAX_YAW_ACCEL = 1.93
ACCEL_WINDOW, JERK_WINDOW, YAW_WINDOW = 8, 15, 5


@lru_cache(maxsize=64)
def savgol_matrix(n: int, window: int, poly: int, deriv: int = 0) -> np.ndarray:
    """(n, n) matrix M with savgol_filter(y) = y @ M.T along the last axis."""
    window = min(window, n)
    if poly >= window:
        raise ValueError(f"savgol: polynomial order {poly} needs a window longer than {window}")
    return savgol_filter(np.eye(n), window, poly, deriv=deriv, delta=DT, axis=0)


def unwrap(heading: np.ndarray) -> np.ndarray:
    """Phase-unwrap headings along the last axis (successive differences wrapped to [-pi, pi))."""
    d = np.diff(heading, axis=-1)
    d = d - 2.0 * np.pi * np.floor((d + np.pi) / (2.0 * np.pi))
    return np.concatenate([heading[..., :1], heading[..., :1] + np.cumsum(d, axis=-1)], axis=-1)


def comfort_signals(lon_accel: np.ndarray, lat_accel: np.ndarray, heading: np.ndarray) -> dict[str, np.ndarray]:
    """The six filtered comfort signals (each (N, T)) from raw (N, T) accelerations and headings."""
    n = lon_accel.shape[-1]
    acc_m = savgol_matrix(n, ACCEL_WINDOW, 2).T
    jerk_m = savgol_matrix(n, JERK_WINDOW, 2, 1).T
    ax = np.round(lon_accel @ acc_m, 8)
    ay = np.round(lat_accel @ acc_m, 8)
    mag = np.round(np.hypot(lon_accel, lat_accel) @ acc_m, 8)
    h = unwrap(heading)
    return {
        "lon_accel": ax,
        "lat_accel": ay,
        "jerk": np.round(mag @ jerk_m, 8),
        "lon_jerk": np.round(ax @ jerk_m, 8),
        "yaw_rate": np.round(h @ savgol_matrix(n, YAW_WINDOW, 2, 1).T, 8),
        "yaw_accel": np.round(h @ savgol_matrix(n, YAW_WINDOW, 3, 2).T, 8),
    }


def is_comfortable(signals: dict[str, np.ndarray]) -> np.ndarray:
    """(N,) bool: every step within all six bounds (strict)."""
    ok = np.all((signals["lon_accel"] > MIN_LON_ACCEL) & (signals["lon_accel"] < MAX_LON_ACCEL), axis=-1)
    ok &= np.all(np.abs(signals["lat_accel"]) < MAX_LAT_ACCEL, axis=-1)
    ok &= np.all(np.abs(signals["jerk"]) < MAX_JERK, axis=-1)
    ok &= np.all(np.abs(signals["lon_jerk"]) < MAX_LON_JERK, axis=-1)
    ok &= np.all(np.abs(signals["yaw_rate"]) < MAX_YAW_RATE, axis=-1)
    ok &= np.all(np.abs(signals["yaw_accel"]) < MAX_YAW_ACCEL, axis=-1)
    return ok


def comfort(lon_accel: np.ndarray, lat_accel: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """C per plan (1.0 / 0.0)."""
    return is_comfortable(comfort_signals(lon_accel, lat_accel, heading)).astype(np.float64)


def past_kinematics(past_poses: np.ndarray, speed0: float, accel0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed, acceleration and yaw rate of the 15 past states (t = -1.5 ... -0.1 s) from (16, 3) past poses."""
    d = np.diff(past_poses, axis=0)  # (15, 3)
    h = past_poses[:-1, 2]
    speed = (d[:, 0] * np.cos(h) + d[:, 1] * np.sin(h)) / DT
    speeds_all = np.concatenate([speed, [speed0]])
    accel = np.diff(speeds_all) / DT
    yaw_rate = unwrap(past_poses[:, 2])
    yaw_rate = np.diff(yaw_rate) / DT
    return speed, accel, yaw_rate


def history_comfort(
    past_lon: np.ndarray, past_lat: np.ndarray, past_heading: np.ndarray, lon: np.ndarray, lat: np.ndarray, heading: np.ndarray
) -> np.ndarray:
    """HC per plan: comfort of the (N, P) past signals followed by the (N, T) future ones."""
    if past_lon.shape[-1] == 0:
        return np.ones(lon.shape[0])
    return comfort(
        np.concatenate([past_lon, lon], axis=-1),
        np.concatenate([past_lat, lat], axis=-1),
        np.concatenate([past_heading, heading], axis=-1),
    )
