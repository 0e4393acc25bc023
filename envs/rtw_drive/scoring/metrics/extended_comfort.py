"""EC, extended comfort (docs/scoring.md section 3), as NAVSIM v2 computes it between two frames.

EC compares this plan's tracked states at 0 ... 3.5 s with those at 0.5 ... 4.0 s of the plan made 0.5 s
earlier (tracked from the ego state of that time). On each 36-state sequence separately it filters four
features (Savitzky-Golay, rounded to 8 decimals): the acceleration magnitude |(a_x, a_y)| (window 8, order 2),
its derivative (window 15, order 2), and the first and second derivatives of the unwrapped heading (window 5,
both order 2). EC = 1 only if the root-mean-square over the 36 states of each difference is at most 0.7 m/s^2,
0.5 m/s^3, 0.1 rad/s and 0.1 rad/s^2. Where no earlier plan exists (a single query) EC is unavailable: 1 with
``ec_available`` = 0, and EPDMS leaves it out.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scoring.metrics.comfort import ACCEL_WINDOW, JERK_WINDOW, YAW_WINDOW, savgol_rounded, unwrap

MAX_ACCEL_RMS = 0.7
MAX_JERK_RMS = 0.5
MAX_YAW_RATE_RMS = 0.1
MAX_YAW_ACCEL_RMS = 0.1
OFFSET_STEPS = 5

_BOUNDS = {"accel": MAX_ACCEL_RMS, "jerk": MAX_JERK_RMS, "yaw_rate": MAX_YAW_RATE_RMS, "yaw_accel": MAX_YAW_ACCEL_RMS}


def ec_features(lon_accel: np.ndarray, heading: np.ndarray, lat_accel: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The four filtered EC features of (N, T) sequences (filtered over these T states only)."""
    mag = np.abs(lon_accel) if lat_accel is None else np.hypot(lon_accel, lat_accel)
    accel = savgol_rounded(mag, ACCEL_WINDOW, 2)
    h = unwrap(heading)
    return {
        "accel": accel,
        "jerk": savgol_rounded(accel, JERK_WINDOW, 2, 1),
        "yaw_rate": savgol_rounded(h, YAW_WINDOW, 2, 1),
        "yaw_accel": savgol_rounded(h, YAW_WINDOW, 2, 2),
    }


def extended_comfort(
    lon_accel: np.ndarray,
    heading: np.ndarray,
    prev_lon_accel: np.ndarray,
    prev_heading: np.ndarray,
    offset: int = OFFSET_STEPS,
) -> np.ndarray:
    """EC per plan (1.0 / 0.0) from (N, T) accelerations and headings of this plan and of the plan made
    ``offset`` steps earlier (both tracked, T states each)."""
    t = lon_accel.shape[-1] - offset
    cur = ec_features(lon_accel[:, :t], heading[:, :t])
    prev = ec_features(prev_lon_accel[:, offset:], prev_heading[:, offset:])
    ok = np.ones(lon_accel.shape[0], dtype=bool)
    for key, bound in _BOUNDS.items():
        ok &= np.sqrt(np.mean((cur[key] - prev[key]) ** 2, axis=-1)) <= bound
    return ok.astype(np.float64)
