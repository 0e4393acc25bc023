"""EP, ego progress (docs/scoring.md sections 3 and 4).

Progress is the arc length along the route centreline between the projections (nearest points) of the ego box
centre at t = 0 and at t = 4 s, clipped at 0. NAVSIM normalises it within the group of trajectories it scores
together: a plan with the scene's reference trajectory (the one PDM-Closed picks), or PDM-Closed's proposals
while it picks. With m a trajectory's multiplier product (PDMS: NC * DAC; EPDMS: NC * DAC * DDC * TLC), the
denominator D is the largest m * progress of the group, and:

- PDMS rule (NAVSIM v1.1): EP = m * progress / D if D > 5 m, else 1 (0 where m = 0). The trajectory's own
  progress is scaled by its m, so NC = 0.5 halves EP (quirk 2 of docs/scoring.md section 5.1);
- EPDMS rule (NAVSIM v2, and PDMS with ``navsim_compat=False``): EP = min(1, progress / D) if D > 5 m, else 1.

For a plan, D = max(m_ref * progress_ref, m_plan * progress_plan).
"""

from __future__ import annotations

import numpy as np

#: Up to this denominator (m) every trajectory gets EP = 1 (or 0, see the PDMS rule).
PROGRESS_THRESHOLD = 5.0
RULES = ("pdms", "epdms")


def normalized_progress(progress: np.ndarray, multiplier: np.ndarray, denominator: np.ndarray, rule: str) -> np.ndarray:
    """EP from raw progress, the trajectory's multiplier product and its group's denominator D (all broadcast).

    :param rule: "pdms" (NAVSIM v1.1) or "epdms" (NAVSIM v2), see the module docstring
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {list(RULES)}, got {rule!r}")
    progress = np.maximum(np.asarray(progress, dtype=np.float64), 0.0)
    multiplier = np.asarray(multiplier, dtype=np.float64)
    denominator = np.asarray(denominator, dtype=np.float64)
    above = denominator > PROGRESS_THRESHOLD
    safe = np.where(above, denominator, 1.0)
    if rule == "pdms":
        return np.where(above, multiplier * progress / safe, np.where(multiplier == 0.0, 0.0, 1.0))
    return np.where(above, np.minimum(progress / safe, 1.0), 1.0)


def _denominator(progress: np.ndarray, multiplier: np.ndarray, reference: np.ndarray) -> np.ndarray:
    own = np.asarray(multiplier, dtype=np.float64) * np.maximum(np.asarray(progress, dtype=np.float64), 0.0)
    return np.maximum(np.asarray(reference, dtype=np.float64), own)


def ego_progress_pdms(
    progress: np.ndarray, multiplier: np.ndarray, reference: np.ndarray, navsim_compat: bool = True
) -> np.ndarray:
    """EP of PDMS per plan, scored with its scene's reference (``navsim_compat=False``: the EPDMS rule).

    :param progress: (N,) the plans' raw progress, m
    :param multiplier: (N,) the plans' NC * DAC
    :param reference: (N,) the reference trajectory's m_ref * progress_ref (PDMS multipliers)
    """
    rule = "pdms" if navsim_compat else "epdms"
    return normalized_progress(progress, multiplier, _denominator(progress, multiplier, reference), rule)


def ego_progress_epdms(progress: np.ndarray, multiplier: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """EP of EPDMS per plan, scored with its scene's reference.

    :param progress: (N,) the plans' raw progress, m
    :param multiplier: (N,) the plans' NC * DAC * DDC * TLC
    :param reference: (N,) the reference trajectory's m_ref * progress_ref (EPDMS multipliers)
    """
    return normalized_progress(progress, multiplier, _denominator(progress, multiplier, reference), "epdms")


def group_progress(progress: np.ndarray, multiplier: np.ndarray, rule: str) -> np.ndarray:
    """EP of (..., G) trajectories normalised within their group (the last axis), as PDM-Closed's selection does.

    :param progress: (..., G) raw progress, m
    :param multiplier: (..., G) multiplier products
    :param rule: "pdms" or "epdms"
    """
    own = np.asarray(multiplier, dtype=np.float64) * np.maximum(np.asarray(progress, dtype=np.float64), 0.0)
    return normalized_progress(progress, multiplier, np.max(own, axis=-1, keepdims=True), rule)
