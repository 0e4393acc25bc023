"""DDC, driving direction compliance (docs/scoring.md section 3).

At each step t >= 1 the box centre's displacement since step t - 1 counts if at step t the centre lies in
no on-route lane or lane-connector polygon (:mod:`rtw_drive.scoring.route_lanes`; each polygon tested on its
own, strictly inside) and, for the
NAVSIM v2 rule, in no intersection polygon. The largest sum of counted displacements over steps
t - 10 ... t (11 displacements, fewer at the start) decides: < 2 m gives 1, < 6 m gives 0.5, otherwise 0.
EPDMS multiplies by the v2 DDC (``ddc``); NAVSIM v1.1 reports DDC with weight 0 in PDMS and without the
intersection rule (``ddc_v1_1``).
"""

from __future__ import annotations

import numpy as np

WINDOW_STEPS = 10
COMPLIANT_DISTANCE = 2.0
VIOLATION_DISTANCE = 6.0


def step_lengths(centers: np.ndarray) -> np.ndarray:
    """(N, T) length of the displacement ending at each step (0 at step 0) of (N, T, 2) centres."""
    step = np.zeros(centers.shape[:2])
    step[:, 1:] = np.hypot(*np.moveaxis(np.diff(centers, axis=1), -1, 0))
    return step


def oncoming_distance(
    centers: np.ndarray, counted: np.ndarray, window: int = WINDOW_STEPS, steps: np.ndarray | None = None
) -> np.ndarray:
    """Largest sum (N,) of the counted displacements over steps t - window ... t.

    :param centers: (N, T, 2) ego box centres
    :param counted: (N, T) True where the displacement ending at that step counts (step 0 never does)
    :param steps: :func:`step_lengths` of ``centers``, if already computed
    """
    n, t = counted.shape
    step = step_lengths(centers) if steps is None else steps
    step = np.where(counted, step, 0.0)
    step[:, 0] = 0.0
    csum = np.concatenate([np.zeros((n, 1)), np.cumsum(step, axis=1)], axis=1)  # csum[:, k] = sum of step[:, :k]
    end = np.arange(1, t + 1)
    start = np.maximum(end - 1 - window, 0)
    return np.max(csum[:, end] - csum[:, start], axis=1) if t else np.zeros(n)


def driving_direction_compliance(distance: np.ndarray) -> np.ndarray:
    """DDC from the largest windowed oncoming distance."""
    return np.where(distance < COMPLIANT_DISTANCE, 1.0, np.where(distance < VIOLATION_DISTANCE, 0.5, 0.0))
