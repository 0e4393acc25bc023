"""DAC, drivable area compliance (SCORING.md section 3).

DAC is 0 if at any of the 41 steps any of the ego's 4 footprint corners lies outside every drivable
polygon (road, intersection, car park), else 1. The scorer tests the corners against the union of the
scene's drivable polygons (exact, see :class:`rtw_drive.scoring.geometry.GridMask`); a corner exactly on the
boundary counts as outside (shapely ``contains``). The per-step flag "off the drivable area" is reused by
NC and TTC.
"""

from __future__ import annotations

import numpy as np


def off_drivable_steps(corner_inside: np.ndarray) -> np.ndarray:
    """(N, T) True where at least one corner is outside: corner_inside is (N, T, 4) bool."""
    return ~np.all(corner_inside, axis=-1)


def drivable_area_compliance(off_road: np.ndarray) -> np.ndarray:
    """DAC per plan from the (N, T) off-road flags."""
    return np.where(np.any(off_road, axis=-1), 0.0, 1.0)
