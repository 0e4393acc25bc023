"""LK, lane keeping (docs/scoring.md section 3, EPDMS).

LK is 0 if the ego box centre is more than 0.5 m from the route centreline (the line EP measures progress
along) at 20 consecutive counted steps (2 s); steps with the centre strictly inside an intersection polygon
neither count nor reset the counter.
"""

from __future__ import annotations

import numpy as np

MAX_DISTANCE = 0.5
MAX_STEPS = 20


def lane_keeping(far: np.ndarray, in_intersection: np.ndarray, max_steps: int = MAX_STEPS) -> np.ndarray:
    """LK per plan from (N, T) flags "centre more than 0.5 m from the route centreline" and "in an intersection".

    The counter of consecutive far counted steps, for all steps at once: the number of far counted steps so far
    minus that number at the last near counted step (a reset; intersection steps change neither).
    """
    far = np.asarray(far, dtype=bool)
    counted = ~np.asarray(in_intersection, dtype=bool)
    n_far = np.cumsum(far & counted, axis=1)
    at_reset = np.where(counted & ~far, n_far, 0)
    worst = (n_far - np.maximum.accumulate(at_reset, axis=1)).max(axis=1, initial=0)
    return np.where(worst >= max_steps, 0.0, 1.0)
