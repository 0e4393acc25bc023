"""TTC, time to collision within bound (SCORING.md section 3).

At each step t where the ego moves (speed >= 5e-3 m/s) the ego box is moved forward along its heading
by speed * dt for dt = 0.3, 0.6 and 0.9 s and tested (separating axes) against the agent boxes at step
t + dt (steps past 4 s are not available and are skipped; agents not valid at that step, and agents in
contact with the ego at t = 0, are ignored). A hit gives TTC = 0 if the agent is ahead (|angle between
the ego heading and the direction from its rear axle at t to the agent's centre at t + dt| < 30
degrees), or if at step t the ego is in several lanes, off the drivable area or in an intersection
(box centre in an intersection-type drivable area or a lane connector) and the agent is not behind
(angle <= 150 degrees). The flags are evaluated lazily, only for hits that need them.

As in NAVSIM, after a hit that is not a violation the agent is ignored for the later projections and
steps of that plan (steps in time order, then the projections 0.3, 0.6, 0.9 s).

PDMS's TTC considers every step t of the 4 s; EPDMS's (``ttc_epdms``) only the steps of its 1 s future
window, t <= 1 s.
"""

from __future__ import annotations

import numpy as np

MOVING_SPEED = 5e-3
AHEAD_ANGLE = np.deg2rad(30.0)
BEHIND_ANGLE = np.deg2rad(150.0)
PROJECTION_STEPS = (3, 6, 9)
EPDMS_WINDOW_STEPS = 10

NO_VIOLATION, VIOLATION, NEEDS_FLAG = 0, 1, 2


def classify_ttc_hits(relative_angle: np.ndarray) -> np.ndarray:
    """VIOLATION if the agent is ahead, NEEDS_FLAG if it is not behind, else NO_VIOLATION."""
    cat = np.where(relative_angle <= BEHIND_ANGLE, NEEDS_FLAG, NO_VIOLATION).astype(np.int8)
    cat[relative_angle < AHEAD_ANGLE] = VIOLATION
    return cat


def time_to_collision(n_plans: int, plan_index: np.ndarray, violation: np.ndarray) -> np.ndarray:
    """TTC per plan: 0 if any hit is a violation, else 1."""
    ttc = np.ones(n_plans)
    ttc[plan_index[violation]] = 0.0
    return ttc
