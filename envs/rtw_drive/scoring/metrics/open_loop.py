"""L2 and open-loop collision at 1, 2 and 3 s (docs/scoring.md section 6), two named conventions.

- ``"uniad"``: the value at that time (L2 error of the waypoint at t; collision flag at t).
- ``"stp3"``: the mean over all waypoints up to t (0.5 s, 1.0 s, ..., t), as VAD and ST-P3 report.

L2 is the Euclidean error between planned and human (x, y), in the ego frame. Open-loop collision uses the
raw (untracked) plan footprint at the waypoint times against the agent boxes at the same time. A waypoint
time at which the scene's human trajectory itself collides is left out: under "uniad" the value is then
not defined (the scorer returns 0 and ``collision_{t}s_valid`` = 0, so that a mean over valid entries
gives the benchmark share); under "stp3" it is left out of the mean (not defined if all are left out).
"""

from __future__ import annotations

import numpy as np

CONVENTIONS = ("uniad", "stp3")
HORIZONS_S = (1, 2, 3)
PLAN_DT = 0.5


def _check(convention: str) -> None:
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {list(CONVENTIONS)}, got {convention!r}")


def l2_errors(plan_xy: np.ndarray, human_xy: np.ndarray, convention: str = "uniad") -> dict[str, np.ndarray]:
    """``{"l2_1s", "l2_2s", "l2_3s"}`` from (N, 8, 2) planned and human waypoints."""
    _check(convention)
    err = np.hypot(*np.moveaxis(plan_xy - human_xy, -1, 0))  # (N, 8)
    out = {}
    for t in HORIZONS_S:
        k = round(t / PLAN_DT)
        out[f"l2_{t}s"] = err[:, k - 1] if convention == "uniad" else err[:, :k].mean(axis=1)
    return out


def collision_rates(collide: np.ndarray, valid: np.ndarray, convention: str = "uniad") -> dict[str, np.ndarray]:
    """``{"collision_{t}s", "collision_{t}s_valid"}`` from (N, 8) waypoint collision and validity flags."""
    _check(convention)
    collide = np.asarray(collide, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    out = {}
    for t in HORIZONS_S:
        k = round(t / PLAN_DT)
        if convention == "uniad":
            ok = valid[:, k - 1]
            val = np.where(ok, collide[:, k - 1], 0.0)
        else:
            cnt = valid[:, :k].sum(axis=1)
            ok = cnt > 0
            val = np.where(ok, (collide[:, :k] * valid[:, :k]).sum(axis=1) / np.maximum(cnt, 1), 0.0)
        out[f"collision_{t}s"] = val
        out[f"collision_{t}s_valid"] = ok.astype(np.float64)
    return out
