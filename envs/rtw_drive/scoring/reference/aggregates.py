"""EP, PDMS, EPDMS and the human filter (docs/scoring.md sections 3 (EP) and 5)."""

from __future__ import annotations

from rtw_drive.scoring.reference.constants import EPDMS_WEIGHTS, HUMAN_FILTER_KEYS, PDMS_WEIGHTS, PROGRESS_THRESHOLD


def multiplier(sub: dict[str, float], version: str) -> float:
    """PDMS (v1.1): NC * DAC; EPDMS (v2): NC * DAC * DDC * TLC."""
    m = sub["nc"] * sub["dac"]
    if version == "epdms":
        m *= sub["ddc"] * sub["tlc"]
    return m


def ego_progress(progress: list[float], multipliers: list[float], version: str, navsim_compat: bool = True) -> list[float]:
    """EP of each of trajectories scored together (a plan and its reference, or PDM-Closed's proposals).

    D = max(m * progress). PDMS (v1.1, quirk 2): m * progress / D if D > 5 m, else 1 (0 where m = 0). EPDMS (v2),
    and PDMS with ``navsim_compat=False``: min(1, progress / D) if D > 5 m, else 1.
    """
    d = max(p * m for p, m in zip(progress, multipliers, strict=True))
    if version == "pdms" and navsim_compat:
        if d > PROGRESS_THRESHOLD:
            return [p * m / d for p, m in zip(progress, multipliers, strict=True)]
        return [1.0 if m != 0.0 else 0.0 for m in multipliers]
    if d > PROGRESS_THRESHOLD:
        return [min(1.0, max(0.0, p / d)) for p in progress]
    return [1.0 for _ in progress]


def pdms(sub: dict[str, float]) -> float:
    """PDMS = NC * DAC * (5 EP + 5 TTC + 2 C) / 12."""
    weighted = sum(w * sub[k] for k, w in PDMS_WEIGHTS.items()) / sum(PDMS_WEIGHTS.values())
    return multiplier(sub, "pdms") * weighted


def epdms(sub: dict[str, float], ec_available: bool) -> float:
    """EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16, EC's weight 0 (/ 14) where EC is
    not available (a single query)."""
    weights = dict(EPDMS_WEIGHTS)
    if not ec_available:
        weights.pop("ec")
    weighted = sum(w * sub[k] for k, w in weights.items()) / sum(weights.values())
    return multiplier(sub, "epdms") * weighted


def human_filter(sub: dict[str, float], human: dict[str, float]) -> dict[str, float]:
    """The plan's EPDMS sub-scores with each of NC, DAC, DDC, TLC, EP, TTC, LK and HC set to 1 where the human
    trajectory, scored alone, gets exactly 0 (EC is not filtered)."""
    return {k: 1.0 if k in HUMAN_FILTER_KEYS and human[k] == 0.0 else v for k, v in sub.items()}
