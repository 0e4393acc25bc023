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
    """LK per plan from (N, T) flags "centre more than 0.5 m from the route centreline" and "in an intersection"."""
    count = np.zeros(far.shape[0], dtype=np.int64)
    worst = np.zeros(far.shape[0], dtype=np.int64)
    for t in range(far.shape[1]):
        count = np.where(in_intersection[:, t], count, np.where(far[:, t], count + 1, 0))
        np.maximum(worst, count, out=worst)
    return np.where(worst >= max_steps, 0.0, 1.0)
