"""PDMS, EPDMS and the EPDMS human filter (SCORING.md section 5).

- PDMS = NC * DAC * (5 EP + 5 TTC + 2 C) / 12 (EP and TTC in their PDMS variants).
- EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16 (EP and TTC in their EPDMS
  variants).
- Human filter (EPDMS only, as NAVSIM v2): for every EPDMS sub-score where the scene's human trajectory
  gets exactly 0, the plan gets 1 for that sub-score before the aggregate is recomputed. The scorer's
  ``epdms`` key has the filter on; ``epdms_unfiltered`` has it off.
"""

from __future__ import annotations

import numpy as np

EPDMS_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")


def pdms(nc: np.ndarray, dac: np.ndarray, ep: np.ndarray, ttc: np.ndarray, comfort: np.ndarray) -> np.ndarray:
    """PDMS from its sub-scores (any matching shapes)."""
    return nc * dac * (5.0 * ep + 5.0 * ttc + 2.0 * comfort) / 12.0


def epdms(
    nc: np.ndarray,
    dac: np.ndarray,
    ddc: np.ndarray,
    tlc: np.ndarray,
    ep: np.ndarray,
    ttc: np.ndarray,
    lk: np.ndarray,
    hc: np.ndarray,
    ec: np.ndarray,
) -> np.ndarray:
    """EPDMS from its sub-scores (any matching shapes)."""
    return nc * dac * ddc * tlc * (5.0 * ep + 5.0 * ttc + 2.0 * lk + 2.0 * hc + 2.0 * ec) / 16.0


def human_filter(sub: dict[str, np.ndarray], human: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """EPDMS sub-scores with the human filter applied (``human`` broadcast against ``sub``)."""
    return {k: np.where(np.asarray(human[k]) == 0.0, 1.0, sub[k]) for k in EPDMS_KEYS}


def filtered_epdms(sub: dict[str, np.ndarray], human: dict[str, np.ndarray]) -> np.ndarray:
    """EPDMS with the human filter on."""
    return epdms(**human_filter(sub, human))
