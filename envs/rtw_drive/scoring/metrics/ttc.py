"""TTC, time to collision within bound (docs/scoring.md section 3).

At each step t where the ego moves (|speed| >= 5e-3 m/s), the ego footprint is moved along its heading by
|speed| * dt for dt = 0, 0.3, 0.6 and 0.9 s (a reversing ego is moved forward too, as NAVSIM does) and tested
against the agent boxes at step t + dt. A hit is a violation (TTC = 0) if the agent is ahead (angle at step t
from the ego heading to the direction from the rear axle to the agent's centre at t + dt < 30 degrees), or if
at step t the ego is in several lanes, off the drivable area or has its rear axle in an intersection polygon
and the agent is not behind (angle <= 150 degrees). The flags are evaluated lazily, only for hits that need
them. After a hit that is not a violation the agent is ignored for the later projections and steps (steps
in time order, then the projections in the order above).

PDMS's TTC (v1.1) tests the steps t = 0 ... 4.0 s (projections past 4 s meet no agent: scenes end at 4 s);
EPDMS's (v2, ``ttc_epdms``) tests t = 0 ... 3.1 s, so that no projection passes 4 s.
"""

from __future__ import annotations

import numpy as np

MOVING_SPEED = 5e-3
AHEAD_ANGLE = np.deg2rad(30.0)
BEHIND_ANGLE = np.deg2rad(150.0)
PROJECTION_STEPS = (0, 3, 6, 9)
#: Last step EPDMS's TTC tests (3.1 s).
EPDMS_LAST_STEP = 31

NO_VIOLATION, VIOLATION, NEEDS_FLAG = 0, 1, 2


def classify_ttc_hits(relative_angle: np.ndarray) -> np.ndarray:
    """VIOLATION if the agent is ahead, NEEDS_FLAG if it is not behind, else NO_VIOLATION (NaN angles: neither
    ahead nor behind, as NAVSIM's comparisons)."""
    cat = np.where(relative_angle > BEHIND_ANGLE, NO_VIOLATION, NEEDS_FLAG).astype(np.int8)
    cat[relative_angle < AHEAD_ANGLE] = VIOLATION
    return cat


def time_to_collision(n_plans: int, plan_index: np.ndarray, violation: np.ndarray) -> np.ndarray:
    """TTC per plan: 0 if any hit is a violation, else 1."""
    ttc = np.ones(n_plans)
    ttc[plan_index[violation]] = 0.0
    return ttc
