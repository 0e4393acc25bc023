"""EC, extended comfort (SCORING.md section 3).

EC compares this plan with the plan made 0.5 s earlier over their overlap. Both are tracked (the earlier
one from the ego state 0.5 s ago, see :func:`rtw_drive.scoring.score`), and their comfort signals
(filtered longitudinal acceleration, jerk magnitude, yaw rate and yaw acceleration, as in
:mod:`rtw_drive.scoring.metrics.comfort`) are compared on the common times: states 0 ... 35 of this plan
(t = 0 ... 3.5 s) against states 5 ... 40 of the earlier one. EC is 1 only if the root-mean-square
differences stay within 0.7 m/s^2 (acceleration), 0.5 m/s^3 (jerk), 0.1 rad/s (yaw rate) and 0.1 rad/s^2
(yaw acceleration). Where no earlier plan exists (a single query), EC = 1 and ``ec_available`` = 0.
"""

from __future__ import annotations

import numpy as np

MAX_ACCEL_RMS = 0.7
MAX_JERK_RMS = 0.5
MAX_YAW_RATE_RMS = 0.1
MAX_YAW_ACCEL_RMS = 0.1
OFFSET_STEPS = 5

_BOUNDS = {"lon_accel": MAX_ACCEL_RMS, "jerk": MAX_JERK_RMS, "yaw_rate": MAX_YAW_RATE_RMS, "yaw_accel": MAX_YAW_ACCEL_RMS}


def extended_comfort(
    current: dict[str, np.ndarray], previous: dict[str, np.ndarray], offset: int = OFFSET_STEPS
) -> np.ndarray:
    """EC per plan from the comfort signals ((N, T) each) of this plan and of the plan made ``offset`` steps earlier."""
    ok = np.ones(next(iter(current.values())).shape[0], dtype=bool)
    for key, bound in _BOUNDS.items():
        cur = current[key][:, : current[key].shape[1] - offset]
        prev = previous[key][:, offset:]
        ok &= np.sqrt(np.mean((cur - prev) ** 2, axis=1)) <= bound
    return ok.astype(np.float64)
