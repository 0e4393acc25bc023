"""TLC, traffic light compliance (docs/scoring.md section 3, EPDMS).

TLC is 0 if at any step (t = 0 included, nothing ignored) the ego footprint intersects (touching included)
the polygon of an on-route lane connector (:mod:`rtw_drive.scoring.route_lanes`, option ``route_lanes``) whose
light is red (state 2) at that step; else 1. Yellow and unknown do not count. The scorer culls by distance (box centre to the
connector's bounds, ego circumradius) and runs the exact test only where needed.
"""

from __future__ import annotations

import numpy as np


def traffic_light_compliance(red_overlap: np.ndarray) -> np.ndarray:
    """TLC per plan from the (N, T) flags "footprint overlaps a red on-route connector"."""
    return np.where(np.any(red_overlap, axis=-1), 0.0, 1.0)
