"""d_E, endpoint distance (docs/scoring.md section 7): the input of the Walk reward.

d_E = |x_8 - x*_8| + |y_8 - y*_8|, the L1 distance between the raw plan's last waypoint (4.0 s) and the
human trajectory's last waypoint, both in the ego frame at t = 0 (the plan's own frame, so that moving and
rotating the whole scene leaves it unchanged).
"""

from __future__ import annotations

import numpy as np


def endpoint_l1(plans: np.ndarray, human_plans: np.ndarray) -> np.ndarray:
    """d_E per plan from (N, 8, >=2) ego-frame plans and the (N, 8, >=2) human plans of their scenes."""
    d = np.abs(plans[:, -1, :2] - human_plans[:, -1, :2])
    return d[:, 0] + d[:, 1]
