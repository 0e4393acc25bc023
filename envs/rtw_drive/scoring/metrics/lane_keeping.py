"""LK, lane keeping (SCORING.md section 3).

LK is 0 if the ego centre (footprint box centre) is more than 0.5 m from the nearest lane centreline
(any lane or connector of the scene) for 20 consecutive steps (2 s); steps in an intersection (centre in
an intersection-type drivable area or a lane-connector polygon) neither count nor reset the counter.
The scorer answers "within 0.5 m of a centreline" exactly (``shapely.dwithin``) behind a raster cull.
"""

from __future__ import annotations

import numpy as np

MAX_DISTANCE = 0.5
MAX_STEPS = 20


def lane_keeping(far: np.ndarray, in_intersection: np.ndarray, max_steps: int = MAX_STEPS) -> np.ndarray:
    """LK per plan from (N, T) flags "centre more than 0.5 m from every centreline" and "in an intersection"."""
    count = np.zeros(far.shape[0], dtype=np.int64)
    worst = np.zeros(far.shape[0], dtype=np.int64)
    for t in range(far.shape[1]):
        count = np.where(in_intersection[:, t], count, np.where(far[:, t], count + 1, 0))
        np.maximum(worst, count, out=worst)
    return np.where(worst >= max_steps, 0.0, 1.0)
