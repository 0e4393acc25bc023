"""PDMS, EPDMS and the EPDMS human filter (docs/scoring.md section 5).

- PDMS = NC * DAC * (5 EP + 5 TTC + 2 C) / 12 (NAVSIM v1.1: NC, EP and TTC in their PDMS variants).
- EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16 where EC is available, and with EC's
  weight 0, / 14, where it is not (a single query: NAVSIM v2 leaves EC undefined there and drops its weight).
- Human filter (EPDMS only, as on NAVSIM v2's main branch): for each of NC, DAC, DDC, TLC, EP, TTC, LK and HC
  where the scene's human trajectory, tracked and scored alone, gets exactly 0, the plan gets 1; the
  multiplier product and the weighted sum are then recomputed. EC is not filtered. The scorer's ``epdms``
  has the filter on, ``epdms_unfiltered`` off.
"""

from __future__ import annotations

import numpy as np

EPDMS_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")
FILTERED_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")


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
    ec_available: np.ndarray | float = 1.0,
) -> np.ndarray:
    """EPDMS from its sub-scores (any matching shapes); EC's weight is 0 where ``ec_available`` is 0."""
    w_ec = 2.0 * np.asarray(ec_available, dtype=np.float64)
    weighted = (5.0 * ep + 5.0 * ttc + 2.0 * lk + 2.0 * hc + w_ec * ec) / (14.0 + w_ec)
    return nc * dac * ddc * tlc * weighted


def human_filter(sub: dict[str, np.ndarray], human: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """EPDMS sub-scores with the human filter applied (``human`` broadcast against ``sub``; EC passes through)."""
    out = dict(sub)
    for k in FILTERED_KEYS:
        out[k] = np.where(np.asarray(human[k]) == 0.0, 1.0, sub[k])
    return out


def filtered_epdms(sub: dict[str, np.ndarray], human: dict[str, np.ndarray], ec_available: np.ndarray | float = 1.0):
    """EPDMS with the human filter on."""
    f = human_filter(sub, human)
    return epdms(**{k: f[k] for k in EPDMS_KEYS}, ec_available=ec_available)
