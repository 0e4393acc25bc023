"""Aggregation: EP, PDMS and EPDMS from the raw sub-scores, the keys of a result, and the values an invalid
plan gets (docs/scoring.md sections 3 and 5).
"""

from __future__ import annotations

import numpy as np

from rtw_drive import METRIC_KEYS
from rtw_drive.scoring.metrics import (
    aggregate,
    open_loop,
    progress,
)

CONVENTIONS = open_loop.CONVENTIONS


SCORE_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "comfort", "lk", "hc", "ec", "pdms", "epdms")
#: Keys beyond the metrics contract: the EPDMS variants of NC, EP and TTC (``nc``, ``ep`` and ``ttc`` are the PDMS
#: ones), v1.1's reported DDC, the v2 / nuPlan comfort test without history, the unfiltered EPDMS, raw progress
#: (m), whether EC had an earlier plan, whether the plan was invalid.
EXTRA_KEYS = (
    "nc_epdms", "ep_epdms", "ttc_epdms", "ddc_v1_1", "comfort_v2", "epdms_unfiltered", "progress", "ec_available",
    "invalid",
)  # fmt: skip
#: Keys of :func:`finish_scores` that an invalid plan gets 0 for.
_ZEROED = (*SCORE_KEYS, "nc_epdms", "ep_epdms", "ttc_epdms", "ddc_v1_1", "comfort_v2", "epdms_unfiltered", "progress")


def pdms_multiplier(raw: dict[str, np.ndarray]) -> np.ndarray:
    """NC * DAC (PDMS, NAVSIM v1.1)."""
    return raw["nc"] * raw["dac"]


def epdms_multiplier(raw: dict[str, np.ndarray]) -> np.ndarray:
    """NC * DAC * DDC * TLC (EPDMS, NAVSIM v2; its NC without the agents touching the ego at t = 0)."""
    return raw["nc_epdms"] * raw["dac"] * raw["ddc"] * raw["tlc"]


def finish_scores(
    raw: dict[str, np.ndarray],
    ref_pdms: np.ndarray,
    ref_epdms: np.ndarray,
    hc: np.ndarray,
    ec: np.ndarray,
    ec_available: np.ndarray,
    navsim_compat: bool = True,
) -> dict[str, np.ndarray]:
    """EP and the aggregates from the raw sub-scores of :func:`rtw_drive.scoring.passes.score_batch`.

    :param ref_pdms: (N,) the reference trajectory's multiplied progress m_ref * progress_ref, PDMS rules
    :param ref_epdms: (N,) the same with the EPDMS rules
    :param navsim_compat: PDMS's EP with NAVSIM v1.1's rule (quirk 2) or, False, with the EPDMS rule
    """
    out = dict(raw)
    out["hc"], out["ec"], out["ec_available"] = hc, ec, ec_available
    out["ep"] = progress.ego_progress_pdms(raw["progress"], pdms_multiplier(raw), ref_pdms, navsim_compat=navsim_compat)
    out["ep_epdms"] = progress.ego_progress_epdms(raw["progress"], epdms_multiplier(raw), ref_epdms)
    out["pdms"] = aggregate.pdms(raw["nc"], raw["dac"], out["ep"], raw["ttc"], raw["comfort"])
    out["epdms_unfiltered"] = aggregate.epdms(**epdms_sub_scores(out), ec_available=ec_available)
    return out


def epdms_sub_scores(d: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The nine EPDMS sub-scores of a result (its EPDMS variants of NC, EP and TTC)."""
    sub = {k: d[k] for k in aggregate.EPDMS_KEYS}
    sub["nc"], sub["ep"], sub["ttc"] = d["nc_epdms"], d["ep_epdms"], d["ttc_epdms"]
    return sub


def result_keys() -> list[str]:
    """Every key of a result of :func:`rtw_drive.scoring.score` (the metrics contract, the extras and the
    open-loop keys per convention), as an empty call returns them."""
    keys = [*METRIC_KEYS, *EXTRA_KEYS]
    for conv in CONVENTIONS:
        for t in open_loop.HORIZONS_S:
            keys += [f"l2_{t}s_{conv}", f"collision_{t}s_{conv}", f"collision_{t}s_valid_{conv}"]
        keys += [f"collision_{t}s_valid" for t in open_loop.HORIZONS_S] if conv == "uniad" else []
    return keys


def apply_invalid(out: dict[str, np.ndarray], invalid: np.ndarray) -> None:
    """Mark the plans that had NaN / inf (``on_invalid="zero"``): their scores 0, their collisions 1, in place."""
    out["invalid"] = invalid.astype(np.float64)
    if not invalid.any():
        return
    for k in _ZEROED:
        out[k] = np.where(invalid, 0.0, out[k])
    for k in list(out):
        if k.startswith("collision_") and "_valid" not in k:
            out[k] = np.where(invalid, 1.0, out[k])
