"""The reference scorer's entry points: :func:`reference_score`, :func:`reference_score_batch` and
:func:`reference_score_states`.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.scene import N_PLAN, N_STATES, Scene
from rtw_drive.scoring.reference.aggregates import epdms_from, epdms_subscores, human_filter, pdms
from rtw_drive.scoring.reference.comfort import extended_comfort, history_comfort
from rtw_drive.scoring.reference.map import _Map
from rtw_drive.scoring.reference.proposals import best_proposal_progress
from rtw_drive.scoring.reference.subscores import _ep, open_loop, score_states
from rtw_drive.scoring.reference.tracking import human_states_full, track_plan


def _check_plan(plan: np.ndarray, name: str = "plan") -> np.ndarray:
    p = np.asarray(plan, dtype=np.float64)
    if p.shape != (N_PLAN, 3):
        raise ValueError(f"{name} must have shape ({N_PLAN}, 3) (x, y, heading at 0.5 ... 4.0 s), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} contains NaN or inf")
    return p


def _closed_loop(scene: Scene, states: np.ndarray, m: _Map, best: tuple[float, float]) -> dict[str, float]:
    sc = score_states(scene, states, m)
    sc["ep"] = _ep(sc["progress"], best[0], sc["nc"] * sc["dac"])
    sc["ep_epdms"] = _ep(sc["progress"], best[1], sc["nc"] * sc["dac"] * sc["ddc"] * sc["tlc"])
    sc["hc"] = history_comfort(scene, states)
    return sc


def _human_scores(scene: Scene, m: _Map, best: tuple[float, float]) -> dict[str, float]:
    out = _closed_loop(scene, human_states_full(scene.human_states), m, best)
    out["ec"] = 1.0
    out["pdms"] = pdms(out)
    out["epdms"] = out["epdms_unfiltered"] = epdms_from(epdms_subscores(out))
    return out


def reference_score_states(scene: Scene, states: np.ndarray) -> dict[str, float]:
    """Closed-loop scores of 41 world-frame rear-axle states (41, 4) ``x, y, heading, speed`` used as they
    are (not tracked), as the human trajectory is scored for the EPDMS human filter (EC = 1, no filter).

    :return: nc, dac, ddc, tlc, ep, ep_epdms, ttc, ttc_epdms, comfort, lk, hc, ec, pdms, epdms, progress
    """
    s = np.asarray(states, dtype=np.float64)
    if s.ndim != 2 or s.shape[0] != N_STATES or s.shape[1] < 4:
        raise ValueError(f"states must have shape ({N_STATES}, 4) (x, y, heading, speed), got {s.shape}")
    m = _Map(scene)
    out = _closed_loop(scene, human_states_full(s[:, :4]), m, best_proposal_progress(scene, m))
    out["ec"] = 1.0
    out["pdms"] = pdms(out)
    out["epdms"] = out["epdms_unfiltered"] = epdms_from(epdms_subscores(out))
    return out


def reference_score(scene: Scene, plan: np.ndarray, previous_plan: np.ndarray | None = None) -> dict[str, float]:
    """Score one ego-frame plan (8, 3) on one scene, per SCORING.md, slowly and simply.

    :param scene: the scene
    :param plan: (8, 3) poses at 0.5 ... 4.0 s in the ego frame at t = 0
    :param previous_plan: the plan made 0.5 s earlier (ego frame at t = -0.5 s), for EC; None: EC = 1
    :return: every key of ``rtw_drive.METRIC_KEYS`` plus ``ec_available``, ``ep_epdms``, ``ttc_epdms``,
        ``epdms_unfiltered``, ``progress`` and the per-convention open-loop keys; ``epdms`` has the human
        filter on
    """
    plans = _check_plan(plan)[None]
    prev = None if previous_plan is None else _check_plan(previous_plan, "previous_plan")[None]
    return reference_score_batch(scene, plans, prev)[0]


def reference_score_batch(scene: Scene, plans: np.ndarray, previous_plans: np.ndarray | None = None) -> list[dict[str, float]]:
    """:func:`reference_score` for several plans (G, 8, 3) of one scene; the map polygons, the proposals and
    the human's scores are computed once. Each plan is still scored on its own, one at a time."""
    plans = np.asarray(plans, dtype=np.float64)
    if plans.ndim != 3 or plans.shape[1:] != (N_PLAN, 3):
        raise ValueError(f"plans must have shape (G, {N_PLAN}, 3), got {plans.shape}")
    for plan in plans:
        _check_plan(plan)
    if previous_plans is not None:
        previous_plans = np.asarray(previous_plans, dtype=np.float64)
        if previous_plans.shape != plans.shape:
            raise ValueError(f"previous_plans must have the shape of plans {plans.shape}, got {previous_plans.shape}")
        for plan in previous_plans:
            _check_plan(plan, "previous_plan")
    m = _Map(scene)
    best = best_proposal_progress(scene, m)
    human_sub = epdms_subscores(_human_scores(scene, m, best))
    results = []
    for g, plan in enumerate(plans):
        previous_plan = None if previous_plans is None else previous_plans[g]
        states = track_plan(scene, plan)
        out = _closed_loop(scene, states, m, best)
        out["ec"] = extended_comfort(scene, states, previous_plan)
        out["ec_available"] = float(previous_plan is not None)
        out["pdms"] = pdms(out)
        out["epdms_unfiltered"] = epdms_from(epdms_subscores(out))
        out["epdms"] = epdms_from(human_filter(epdms_subscores(out), human_sub))
        out.update(open_loop(scene, plan, m))
        results.append(out)
    return results
