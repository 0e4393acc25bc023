"""PDM-Closed's intelligent driver model (docs/scoring.md section 4).

One forward-Euler step of 0.1 s for a batch of proposals: the acceleration

    a = a_max * (1 - (v / v_target) ** 10 - (s_star / gap) ** 2),
    s_star = g_min + v * T + v * (v - v_lead) / (2 * sqrt(a_max * b)),
    gap = max(lead_progress - progress - lead_rear_length, g_min),

clipped to [-b, a_max], then progress += 0.1 v and v += 0.1 a (the speed is not clipped at 0, and s_star not
at g_min, as in NAVSIM).
"""

from __future__ import annotations

import numpy as np

MIN_GAP = 1.0  #: g_min, m
HEADWAY = 1.5  #: T, s
MAX_ACCELERATION = 1.5  #: a_max, m/s^2
MAX_DECELERATION = 3.0  #: b (comfortable deceleration, also the clip), m/s^2
EXPONENT = 10.0  #: acceleration exponent
DT = 0.1


def idm_step(
    progress: np.ndarray,
    speed: np.ndarray,
    target_speed: np.ndarray,
    lead_progress: np.ndarray,
    lead_speed: np.ndarray,
    lead_rear_length: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One IDM step; every argument broadcasts to the batch.

    :param progress: arc length of the ego along its path, m
    :param speed: ego speed, m/s
    :param target_speed: desired free-road speed, m/s (> 0)
    :param lead_progress: arc length of the leader (ego progress plus the distance to it), m
    :param lead_speed: leader speed along the ego heading, m/s
    :param lead_rear_length: length subtracted from the leader's progress, m
    :return: next progress and speed
    """
    s_star = MIN_GAP + speed * HEADWAY + speed * (speed - lead_speed) / (2.0 * np.sqrt(MAX_ACCELERATION * MAX_DECELERATION))
    gap = np.maximum(lead_progress - progress - lead_rear_length, MIN_GAP)
    accel = MAX_ACCELERATION * (1.0 - (speed / target_speed) ** EXPONENT - (s_star / gap) ** 2)
    accel = np.clip(accel, -MAX_DECELERATION, MAX_ACCELERATION)
    return progress + DT * speed, speed + DT * accel
