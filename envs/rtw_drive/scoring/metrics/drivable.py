"""DAC, drivable area compliance (docs/scoring.md section 3).

DAC is 0 if at any of the 41 steps one of the ego's 4 footprint corners is strictly inside no drivable
polygon (road, intersection, car park), each polygon tested on its own: a point on a polygon's boundary is
outside it, also where two polygons share that boundary (NAVSIM's per-polygon ``contains``). The per-step flag
"off the drivable area" is reused by NC and TTC.
"""

from __future__ import annotations

import numpy as np


def off_drivable_steps(corner_inside: np.ndarray) -> np.ndarray:
    """(N, T) True where at least one corner is outside: corner_inside is (N, T, 4) bool."""
    c = corner_inside
    return ~(c[..., 0] & c[..., 1] & c[..., 2] & c[..., 3]) if c.shape[-1] == 4 else ~np.all(c, axis=-1)


def drivable_area_compliance(off_road: np.ndarray) -> np.ndarray:
    """DAC per plan from the (N, T) off-road flags."""
    return np.where(np.any(off_road, axis=-1), 0.0, 1.0)
