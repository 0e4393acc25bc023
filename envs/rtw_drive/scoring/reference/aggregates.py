"""Section 5: PDMS, EPDMS and the EPDMS human filter on dicts of sub-scores."""

from __future__ import annotations

from rtw_drive.scoring.reference.constants import (
    HUMAN_FILTER_KEYS,
)


def pdms(m: dict[str, float]) -> float:
    """PDMS = NC * DAC * (5 EP + 5 TTC + 2 C) / 12."""
    return m["nc"] * m["dac"] * (5 * m["ep"] + 5 * m["ttc"] + 2 * m["comfort"]) / 12.0


def epdms_from(sub: dict[str, float]) -> float:
    """EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16 from its nine sub-scores."""
    mult = sub["nc"] * sub["dac"] * sub["ddc"] * sub["tlc"]
    return mult * (5 * sub["ep"] + 5 * sub["ttc"] + 2 * sub["lk"] + 2 * sub["hc"] + 2 * sub["ec"]) / 16.0


def epdms_subscores(m: dict[str, float]) -> dict[str, float]:
    """The nine EPDMS sub-scores of a metrics dict (EP and TTC in their EPDMS variants)."""
    sub = {k: m[k] for k in HUMAN_FILTER_KEYS}
    sub["ep"], sub["ttc"] = m["ep_epdms"], m["ttc_epdms"]
    return sub


def human_filter(sub: dict[str, float], human_sub: dict[str, float]) -> dict[str, float]:
    """EPDMS sub-scores where the human gets exactly 0 are set to 1 for the plan (NAVSIM v2)."""
    return {k: 1.0 if human_sub[k] == 0.0 else v for k, v in sub.items()}
