"""PDM-Closed, the planner whose trajectory NAVSIM scores every plan against for EP (docs/scoring.md section 4).

Per scene, once: the constant-velocity forecast (:mod:`.forecast`), the 15 IDM proposals
(:mod:`.proposals`, :mod:`.idm`), each tracked as a plan is and scored against the forecast
(:mod:`.selection`); the first best one is the scene's reference. NAVSIM v1.1 picks with PDMS (the reference
of PDMS's EP), NAVSIM v2 with EPDMS (the reference of EPDMS's EP), so a scene has up to two references.

:func:`pdm_closed_reference` runs the whole pipeline; it also runs the selection alone on given candidate
trajectories (``proposals=``), which is how the scorer takes given references.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rtw_drive.scenes.scene import N_STATES, Scene
from rtw_drive.scoring.route_lanes import DEFAULT_ROUTE_LANES, check_route_lanes

from .forecast import Forecast, build_forecast
from .idm import idm_step
from .proposals import Proposals, generate_proposals, proposal_paths, starting_lane
from .selection import VERSIONS, ForecastScorer, SelectionMap, select

__all__ = [
    "VERSIONS",
    "Forecast",
    "ForecastScorer",
    "PDMClosedReference",
    "Proposals",
    "SelectionMap",
    "build_forecast",
    "check_references",
    "generate_proposals",
    "idm_step",
    "pdm_closed_reference",
    "proposal_paths",
    "select",
    "starting_lane",
]


@dataclass(frozen=True)
class PDMClosedReference:
    """A scene's PDM-Closed reference: the candidates, their selection scores and the choice per version."""

    proposals: np.ndarray  #: (K, 41, 3) world-frame rear-axle poses of the candidates
    states: np.ndarray  #: (K, 41, F) the candidates as tracked
    choice: dict[str, int]  #: index of the reference per version ("pdms": v1.1's pick, "epdms": v2's)
    selection_scores: dict[str, np.ndarray]  #: (K,) selection score per version
    speed_limit: float | None = None  #: the starting lane's speed limit used (None for given candidates)
    starting_lane: int | None = None  #: the starting lane's id (None for given candidates)

    def poses(self, version: str) -> np.ndarray:
        """(41, 3) the reference of ``version``."""
        return self.proposals[self.choice[version]]


def check_references(references: np.ndarray, name: str = "references") -> np.ndarray:
    """``references`` as a float (K, 41, 3) array of finite world-frame poses (ValueError otherwise)."""
    arr = np.asarray(references, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[0] < 1 or arr.shape[1:] != (N_STATES, 3):
        raise ValueError(f"{name} must have shape (K, {N_STATES}, 3) or ({N_STATES}, 3), got {np.shape(references)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contain NaN or inf")
    return arr


def pdm_closed_reference(
    scene: Scene,
    track: Callable[[np.ndarray], np.ndarray],
    comfort: Callable[[np.ndarray], np.ndarray],
    proposals: np.ndarray | None = None,
    pdms_ep_rule: str = "pdms",
    selection_map: SelectionMap | None = None,
    route_lanes: str = DEFAULT_ROUTE_LANES,
) -> PDMClosedReference:
    """The scene's references.

    :param scene: the scene
    :param track: maps (K, 41, 3) reference poses to (K, 41, F) tracked states (the scorer's tracker, from the
        scene's initial ego state)
    :param comfort: maps tracked states to their (K,) C (the scorer's comfort test)
    :param proposals: optional (K, 41, 3) candidates to select from instead of PDM-Closed's own proposals
        (K = 1: that trajectory is the reference)
    :param pdms_ep_rule: EP normalisation of the PDMS selection ("pdms": NAVSIM v1.1; "epdms": the corrected
        rule of ``navsim_compat=False``)
    :param selection_map: the scene's :class:`SelectionMap` if already built (with the same ``route_lanes``)
    :param route_lanes: the on-route lanes (:mod:`rtw_drive.scoring.route_lanes`) of the starting lane, the red
        connectors of the forecast and the selection's DDC
    """
    route_lanes = check_route_lanes(route_lanes)
    forecast = build_forecast(scene, route_lanes)
    if proposals is None:
        own = generate_proposals(scene, forecast, route_lanes)
        poses, limit, lane = own.poses, own.speed_limit, own.starting_lane
    else:
        poses, limit, lane = check_references(proposals, "proposals"), None, None
    states = track(poses)
    if len(poses) == 1:
        ones = np.ones(1)
        return PDMClosedReference(poses, states, dict.fromkeys(VERSIONS, 0), dict.fromkeys(VERSIONS, ones), limit, lane)
    scorer = ForecastScorer(scene, states, forecast, selection_map, route_lanes)
    scores = {
        "pdms": scorer.scores("pdms", comfort=comfort(states), ep_rule=pdms_ep_rule)["score"],
        "epdms": scorer.scores("epdms")["score"],
    }
    return PDMClosedReference(poses, states, {v: select(s) for v, s in scores.items()}, scores, limit, lane)
