"""DDC, driving direction compliance (SCORING.md section 3).

While the ego centre (the centre of its footprint box) is outside every lane that runs in the route's
direction, and not in an intersection, its displacement is added up; the largest sum over any 1 s window
(10 consecutive 0.1 s displacements) decides: < 2 m gives 1, < 6 m gives 0.5, otherwise 0. A
displacement counts when the state it ends in is outside. (NAVSIM sums 11 increments; SCORING.md says
1 s, i.e. 10.)

"A lane that runs in the route's direction": the scorer builds, per scene, the region covered by the
pieces of lane polygons (one quadrilateral per centreline segment) whose segment heading is within 90
degrees of the route centreline's heading at the projection of the segment's midpoint onto the route.
Inside a lane this equals the per-point rule (lane heading at the ego position versus route heading at
the ego's projection) up to the difference between the projection of the ego position and of the
nearest centreline point, which only matters where the route turns sharply (in intersections, which
are excluded). "In an intersection" is the ego centre inside an intersection-type drivable area or a
lane-connector polygon.
"""

from __future__ import annotations

import numpy as np

WINDOW_STEPS = 10
COMPLIANT_DISTANCE = 2.0
VIOLATION_DISTANCE = 6.0


def oncoming_distance(centers: np.ndarray, outside: np.ndarray, window: int = WINDOW_STEPS) -> np.ndarray:
    """Largest displacement sum (N,) over any ``window`` consecutive steps spent outside.

    :param centers: (N, T, 2) ego box centres
    :param outside: (N, T) True where the centre is outside every same-direction lane (and not in an intersection)
    """
    step = np.hypot(*np.moveaxis(np.diff(centers, axis=1), -1, 0))  # (N, T-1)
    step = np.where(outside[:, 1:], step, 0.0)
    csum = np.concatenate([np.zeros((len(step), 1)), np.cumsum(step, axis=1)], axis=1)
    w = min(window, step.shape[1])
    return np.max(csum[:, w:] - csum[:, :-w], axis=1) if w > 0 else np.zeros(len(step))


def driving_direction_compliance(distance: np.ndarray) -> np.ndarray:
    """DDC from the largest 1 s oncoming displacement."""
    return np.where(distance < COMPLIANT_DISTANCE, 1.0, np.where(distance < VIOLATION_DISTANCE, 0.5, 0.0))
