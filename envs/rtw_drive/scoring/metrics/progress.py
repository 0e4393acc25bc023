"""EP, ego progress (SCORING.md sections 3 and 4).

Progress is the arc length along the route centreline between the projections (nearest points,
``shapely.line_locate_point``) of the ego box centre at t = 0 and at t = 4 s, clipped at 0. EP divides it
by the largest progress among the scene's safe reference proposals (NC > 0 and DAC > 0; for the EPDMS
variant also DDC > 0 and TLC > 0), or by the plan's own progress where that is larger; if that largest
progress is at most 5 m, EP = 1. A plan whose own multiplier product (NC * DAC, resp.
NC * DAC * DDC * TLC) is 0 gets EP = 0. The raw (unweighted) progress is used, as SCORING.md states.
"""

from __future__ import annotations

import numpy as np

PROGRESS_THRESHOLD = 5.0


def ego_progress(progress: np.ndarray, multiplier: np.ndarray, best_reference: np.ndarray) -> np.ndarray:
    """EP per plan.

    :param progress: (N,) metres along the route (>= 0)
    :param multiplier: (N,) the plan's own multiplier product
    :param best_reference: (N,) largest progress among the safe reference proposals of the plan's scene
    """
    progress = np.maximum(np.asarray(progress, dtype=np.float64), 0.0)
    denom = np.maximum(best_reference, progress)
    ep = np.where(denom > PROGRESS_THRESHOLD, progress / np.where(denom > 0, denom, 1.0), 1.0)
    return np.where(np.asarray(multiplier) > 0, ep, 0.0)
