"""The constants of SCORING.md as the reference scorer reads them (tracker, sub-score thresholds, comfort
bounds, IDM proposals, aggregates), and its angle wrap.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH

MAX_STEER = np.pi / 3
TAU_ACCEL, TAU_STEER = 0.2, 0.05
Q_LON, R_LON = 10.0, 1.0
Q_LAT, R_LAT = np.diag([1.0, 10.0, 0.0]), 1.0
HORIZON = 10
JERK_PENALTY, CURVATURE_RATE_PENALTY, INITIAL_CURVATURE_PENALTY = 1e-4, 1e-2, 1e-10
STOP_GAIN, STOP_VELOCITY = 0.5, 0.2

STOPPED_SPEED = 0.05  # NC
TTC_MOVING_SPEED = 5e-3
TTC_STEPS = (3, 6, 9)
TTC_EPDMS_LAST_STEP = 10
AHEAD_DEG, BEHIND_DEG = 30.0, 150.0
PROGRESS_THRESHOLD = 5.0
DDC_WINDOW = 10  # displacements in 1 s
DDC_OK, DDC_BAD = 2.0, 6.0
LK_DIST, LK_STEPS = 0.5, 20
COMFORT_BOUNDS = {
    "lon_accel": (-4.05, 2.40),
    "lat_accel": (-4.89, 4.89),
    "jerk": (-8.37, 8.37),
    "lon_jerk": (-4.13, 4.13),
    "yaw_rate": (-0.95, 0.95),
    "yaw_accel": (-1.93, 1.93),
}
EC_BOUNDS = {"lon_accel": 0.7, "jerk": 0.5, "yaw_rate": 0.1, "yaw_accel": 0.1}
IDM_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
IDM_OFFSETS = (0.0, 1.0, -1.0)
IDM_MIN_GAP, IDM_HEADWAY, IDM_ACCEL, IDM_DECEL, IDM_EXPONENT = 1.0, 1.5, 1.5, 3.0, 4.0
PATH_EXTENSION = 1000.0
DEFAULT_SPEED_LIMIT = 15.0

#: sub-scores the human filter (SCORING.md section 5) applies to
HUMAN_FILTER_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")
CONVENTIONS = ("uniad", "stp3")

CENTER_OFFSET = (EGO_FRONT - EGO_REAR) / 2.0  # rear axle -> box centre
EGO_RADIUS = float(np.hypot((EGO_FRONT + EGO_REAR) / 2.0, EGO_WIDTH / 2.0))  # box centre -> corner


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)
