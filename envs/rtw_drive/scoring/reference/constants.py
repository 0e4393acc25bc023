"""The constants of docs/scoring.md, as the reference scorer reads them, and two angle helpers.

Plain numbers only: the reference shares the scene model and the vehicle dimensions with the fast scorer and
nothing else.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.scene import DT, LIGHT_RED, N_PAST, N_PLAN, N_STATES, PLAN_STEP  # noqa: F401
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_LENGTH, EGO_REAR, EGO_WHEELBASE, EGO_WIDTH  # noqa: F401

# section 1: the box centre lies 1.461 m ahead of the rear axle
CENTER_OFFSET = (EGO_FRONT - EGO_REAR) / 2.0

# section 2: tracking
MAX_STEERING = np.pi / 3
ACCEL_TIME_CONSTANT, STEERING_TIME_CONSTANT = 0.2, 0.05
LON_STATE_COST, LON_INPUT_COST = 10.0, 1.0
LAT_STATE_COSTS, LAT_INPUT_COST = (1.0, 10.0, 0.0), 1.0
HORIZON = 10
JERK_PENALTY, CURVATURE_RATE_PENALTY, INITIAL_CURVATURE_PENALTY = 1e-4, 1e-2, 1e-10
STOP_GAIN, STOP_SPEED = 0.5, 0.2

# section 3: sub-scores
#: the values of the ``route_lanes`` option (which lanes are on route), the first the default
ROUTE_LANES = ("roadblocks", "listed")
STOPPED_SPEED = 0.05  #: NC: ego / agent "stopped" at or below this |speed|
AHEAD_DEG, BEHIND_DEG = 30.0, 150.0
TTC_MOVING_SPEED = 5e-3
TTC_STEPS = (0, 3, 6, 9)  #: projections 0, 0.3, 0.6, 0.9 s
TTC_LAST_STEP = {"pdms": N_STATES - 1, "epdms": N_STATES - 1 - TTC_STEPS[-1]}  #: 4.0 s resp. 3.1 s
DDC_WINDOW = 10  #: steps t - 10 ... t: 11 displacements
DDC_OK, DDC_BAD = 2.0, 6.0
LK_DISTANCE, LK_STEPS = 0.5, 20
PROGRESS_THRESHOLD = 5.0
AGENT_KINDS_AT_FAULT_ZERO = ("vehicle", "pedestrian", "cyclist")  #: an at-fault contact gives 0 (else 0.5)

#: v1.1 comfort bounds, in NAVSIM's order of the six checks (strict)
COMFORT_BOUNDS = {
    "lon_accel": (-4.05, 2.40),
    "lat_accel": (-4.89, 4.89),
    "jerk": (-8.37, 8.37),
    "lon_jerk": (-4.13, 4.13),
    "yaw_accel": (-1.93, 1.93),
    "yaw_rate": (-0.95, 0.95),
}
EC_BOUNDS = {"acceleration": 0.7, "jerk": 0.5, "yaw_rate": 0.1, "yaw_accel": 0.1}
HISTORY_KEYFRAMES = (0, 5, 10, 15)  #: rows of the past poses NAVSIM's 2 Hz history holds
N_HISTORY = 14  #: past states in HC: t = -1.5 ... -0.2 s

# section 4: PDM-Closed
SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
LATERAL_OFFSETS = (0.0, -1.0, 1.0)
DEFAULT_SPEED_LIMIT = 15.0
IDM_MIN_GAP, IDM_HEADWAY, IDM_MAX_ACCEL, IDM_MAX_DECEL, IDM_EXPONENT = 1.0, 1.5, 1.5, 3.0, 10
FORECAST_RADIUS = 100.0
FORECAST_LIMITS = {"vehicle": 50, "pedestrian": 25, "cyclist": 10, "static": 50}
FORECAST_STEPS = 2  #: the forecast is re-placed every 2 steps (0.2 s)
TRAJECTORY_STEPS = 50  #: PDM-Closed plans 5 s: its corridor and its forecast reach that far
LEADER_UPDATE = 2  #: the leader is chosen at even steps

# section 5
PDMS_WEIGHTS = {"ep": 5.0, "ttc": 5.0, "comfort": 2.0}
EPDMS_WEIGHTS = {"ep": 5.0, "ttc": 5.0, "lk": 2.0, "hc": 2.0, "ec": 2.0}
HUMAN_FILTER_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")

VERSIONS = ("pdms", "epdms")


def wrap(angle: float) -> float:
    """Angle in [-pi, pi)."""
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


def unwrap(headings: np.ndarray) -> np.ndarray:
    """Headings made continuous by whole turns: each step's jump is rounded to turns and removed (NAVSIM's rule)."""
    h = np.asarray(headings, dtype=np.float64)
    turns = np.concatenate([[0.0], np.cumsum(np.round(np.diff(h) / (2.0 * np.pi)))])
    return h - 2.0 * np.pi * turns
