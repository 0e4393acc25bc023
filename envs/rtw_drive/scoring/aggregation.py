"""Aggregation: EP, PDMS and EPDMS from the raw sub-scores, the keys of a result, and the values an invalid
plan gets.
"""

from __future__ import annotations

import numpy as np

from rtw_drive import METRIC_KEYS
from rtw_drive.scoring.metrics import (
    aggregate,
    open_loop,
    progress,
)
from rtw_drive.scoring.tracking import (
    ACCEL,
    HEADING,
    SPEED,
    YAW_RATE,
)

CONVENTIONS = open_loop.CONVENTIONS


SCORE_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "comfort", "lk", "hc", "ec", "pdms", "epdms")
EXTRA_KEYS = ("ep_epdms", "ttc_epdms", "epdms_unfiltered", "progress", "ec_available", "invalid")


def _comfort_inputs(states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return states[..., ACCEL], states[..., SPEED] * states[..., YAW_RATE], states[..., HEADING]


def _finish(raw: dict[str, np.ndarray], best: np.ndarray, best_e: np.ndarray, hc: np.ndarray, ec: np.ndarray,
            c: np.ndarray) -> dict[str, np.ndarray]:  # fmt: skip
    """EP and aggregates from raw sub-scores."""
    out = dict(raw)
    out["comfort"], out["hc"], out["ec"] = c, hc, ec
    out["ep"] = progress.ego_progress(raw["progress"], raw["nc"] * raw["dac"], best)
    out["ep_epdms"] = progress.ego_progress(raw["progress"], raw["nc"] * raw["dac"] * raw["ddc"] * raw["tlc"], best_e)
    out["pdms"] = aggregate.pdms(raw["nc"], raw["dac"], out["ep"], raw["ttc"], c)
    out["epdms_unfiltered"] = aggregate.epdms(
        raw["nc"], raw["dac"], raw["ddc"], raw["tlc"], out["ep_epdms"], raw["ttc_epdms"], raw["lk"], hc, ec
    )
    return out


def _epdms_sub(d: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    sub = {k: d[k] for k in aggregate.EPDMS_KEYS}
    sub["ep"], sub["ttc"] = d["ep_epdms"], d["ttc_epdms"]
    return sub


def _empty_keys() -> list[str]:
    keys = [*METRIC_KEYS, *EXTRA_KEYS]
    for conv in CONVENTIONS:
        for t in open_loop.HORIZONS_S:
            keys += [f"l2_{t}s_{conv}", f"collision_{t}s_{conv}", f"collision_{t}s_valid_{conv}"]
        keys += [f"collision_{t}s_valid" for t in open_loop.HORIZONS_S] if conv == "uniad" else []
    return keys


def _apply_invalid(out: dict[str, np.ndarray], invalid: np.ndarray) -> None:
    out["invalid"] = invalid.astype(np.float64)
    if not invalid.any():
        return
    for k in (*SCORE_KEYS, "ep_epdms", "ttc_epdms", "epdms_unfiltered", "progress"):
        out[k] = np.where(invalid, 0.0, out[k])
    for k in list(out):
        if k.startswith("collision_") and "_valid" not in k:
            out[k] = np.where(invalid, 1.0, out[k])
