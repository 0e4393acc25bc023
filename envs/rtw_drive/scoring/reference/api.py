"""Entry points of the reference scorer: plans scored one at a time on one scene (docs/scoring.md sections 2-7)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from rtw_drive.scenes.scene import DT, N_PLAN, N_STATES, Scene
from rtw_drive.scoring.reference import aggregates
from rtw_drive.scoring.reference.comfort import comfort_flags_v2, extended_comfort, history_states
from rtw_drive.scoring.reference.constants import VERSIONS
from rtw_drive.scoring.reference.map import SceneMap
from rtw_drive.scoring.reference.observation import truth_observation
from rtw_drive.scoring.reference.proposals import pdm_closed
from rtw_drive.scoring.reference.subscores import open_loop, trajectory_subscores
from rtw_drive.scoring.reference.tracking import (
    ACCEL,
    HEADING,
    N_COLUMNS,
    SPEED,
    YAW_ACCEL,
    YAW_RATE,
    X,
    Y,
    ego_start,
    previous_plan_states,
    track,
    track_plan,
)

#: ``references`` of :func:`reference_score_batch`: (K, 41, 3) poses for both versions, or one array per version
References = np.ndarray | Mapping[str, np.ndarray] | None


def _check_plans(plans, name: str) -> np.ndarray:
    p = np.asarray(plans, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (N_PLAN, 3):
        raise ValueError(f"{name} must have shape (G, {N_PLAN}, 3) (x, y, heading at 0.5 ... 4.0 s), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} contains NaN or inf")
    return p


def _reference_poses(scene: Scene, m: SceneMap, navsim_compat: bool, references: References) -> dict[str, np.ndarray]:
    """EP's reference poses (41, 3) per version (section 4): PDM-Closed's choice among its own proposals, the
    given poses (K = 1), or PDM-Closed's choice among K > 1 given candidates (its selection alone). Without
    given ones, a scene that stores its reference (``scene.ep_reference``) uses it for both versions."""
    if references is None and getattr(scene, "ep_reference", None) is not None:
        references = np.asarray(scene.ep_reference, dtype=np.float64)[None]
    if isinstance(references, Mapping) and set(references) != set(VERSIONS):
        raise ValueError(f"references: a mapping needs exactly the keys {list(VERSIONS)}, got {sorted(references)}")
    out = {}
    for version in VERSIONS:
        given = references[version] if isinstance(references, Mapping) else references
        if given is None:
            out[version] = pdm_closed(scene, version, navsim_compat, m=m).poses
            continue
        given = np.asarray(given, dtype=np.float64)
        if given.ndim == 2:
            given = given[None]
        if given.ndim != 3 or len(given) == 0 or given.shape[1:] != (N_STATES, 3) or not np.all(np.isfinite(given)):
            raise ValueError(
                f"references must be finite world-frame rear-axle poses of shape (K, {N_STATES}, 3) or ({N_STATES}, 3), "
                f"got shape {given.shape}"
            )
        out[version] = given[0] if len(given) == 1 else pdm_closed(scene, version, navsim_compat, given, m).poses
    return out


class _SceneContext:
    """What the plans of one scene share: the map, the scene's real future as each version sees it, the tracked
    references with their progress and multiplier, HC's past states and the human trajectory's sub-scores."""

    def __init__(self, scene: Scene, navsim_compat: bool, references: References, route_lanes: str = "roadblocks"):
        self.scene, self.navsim_compat = scene, navsim_compat
        self.m = SceneMap(scene, route_lanes)
        self.obs = {v: truth_observation(scene, self.m, v) for v in VERSIONS}
        ego = scene.ego
        self.history = history_states(ego.past_poses, ego.speed, ego.acceleration, ego.past_speeds, ego.past_accelerations)
        start = ego_start(scene, navsim_compat)
        self.refs: dict[str, tuple[float, float]] = {}  # per version: the reference's progress and multiplier
        for version, poses in _reference_poses(scene, self.m, navsim_compat, references).items():
            sub = trajectory_subscores(self.m, self.obs[version], track(poses, start, navsim_compat), version)
            self.refs[version] = (sub["progress"], aggregates.multiplier(sub, version))
        self.human = human_subscores(scene, self.m, self.obs["epdms"], navsim_compat)

    def ep(self, sub: dict[str, float], version: str) -> float:
        """The plan's EP, scored together with the references (section 3)."""
        ref_progress, ref_multiplier = self.refs[version]
        prog, mult = [ref_progress, sub["progress"]], [ref_multiplier, aggregates.multiplier(sub, version)]
        return aggregates.ego_progress(prog, mult, version, self.navsim_compat)[-1]


def human_subscores(scene: Scene, m: SceneMap, obs, navsim_compat: bool = True) -> dict[str, float]:
    """The human trajectory scored alone for the filter (section 5): its poses at 0.5 ... 4.0 s as a plan,
    tracked, EPDMS sub-scores with no history (HC = 1) and no reference (EP of itself alone)."""
    sub = trajectory_subscores(m, obs, track_plan(scene, scene.human_plan, navsim_compat), "epdms")
    sub["ep"] = aggregates.ego_progress([sub["progress"]], [aggregates.multiplier(sub, "epdms")], "epdms")[0]
    return sub


def _metrics(ctx: _SceneContext, states: np.ndarray, ec: float | None) -> dict[str, float]:
    """Both versions' sub-scores and aggregates of one tracked trajectory (``ec`` None: EC unavailable)."""
    v1 = trajectory_subscores(ctx.m, ctx.obs["pdms"], states, "pdms")
    v2 = trajectory_subscores(ctx.m, ctx.obs["epdms"], states, "epdms", ctx.history)
    v1["ep"], v2["ep"] = ctx.ep(v1, "pdms"), ctx.ep(v2, "epdms")
    v2["ec"] = 1.0 if ec is None else ec
    available = ec is not None
    return {
        "nc": v1["nc"], "dac": v1["dac"], "ttc": v1["ttc"], "ep": v1["ep"], "comfort": v1["comfort"],
        "ddc_v1_1": v1["ddc"], "comfort_v2": float(all(comfort_flags_v2(states))), "pdms": aggregates.pdms(v1),
        "nc_epdms": v2["nc"], "ttc_epdms": v2["ttc"], "ep_epdms": v2["ep"],
        "ddc": v2["ddc"], "tlc": v2["tlc"], "lk": v2["lk"], "hc": v2["hc"], "ec": v2["ec"], "ec_available": float(available),
        "epdms_unfiltered": aggregates.epdms(v2, available),
        "epdms": aggregates.epdms(aggregates.human_filter(v2, ctx.human), available),
        "progress": v1["progress"],
    }  # fmt: skip


def reference_score_batch(
    scene: Scene,
    plans: np.ndarray,
    previous_plans: np.ndarray | None = None,
    *,
    navsim_compat: bool = True,
    references: References = None,
    route_lanes: str = "roadblocks",
) -> list[dict[str, float]]:
    """Score ego-frame plans (G, 8, 3) of one scene, each on its own (sections 2-7); what they share (the map,
    PDM-Closed's reference, the human's scores) is computed once.

    :param scene: the scene
    :param plans: (G, 8, 3) poses at 0.5 ... 4.0 s in the ego frame at t = 0
    :param previous_plans: (G, 8, 3) plans made 0.5 s earlier (ego frame at t = -0.5 s), for EC; None: EC is
        unavailable (``ec`` = 1, ``ec_available`` = 0, EPDMS without EC)
    :param navsim_compat: True reproduces NAVSIM's quirks (docs/scoring.md section 5.1); False corrects them
    :param references: EP's reference instead of PDM-Closed's own (section 4): world-frame rear-axle poses at
        t = 0, 0.1, ..., 4 s, (41, 3) or (1, 41, 3) for the reference itself, (K, 41, 3) for K > 1 candidates that
        PDM-Closed's selection picks from (per version, against its forecast); or a mapping
        ``{"pdms": ..., "epdms": ...}`` with one such array per version. The reference is tracked from the ego
        state and scored on the scene's future like a plan
    :param route_lanes: which lanes are on route for DDC, TLC and PDM-Closed (docs/scoring.md section 3):
        "roadblocks" (default: the route's lanes, the same-direction lanes beside them, the connectors joining
        them) or "listed" (``scene.route_lane_ids`` only)
    :return: per plan a flat dict: every ``rtw_drive.METRIC_KEYS`` key (``nc``, ``ttc``, ``ep`` are PDMS's, NAVSIM
        v1.1; ``ddc`` is v2's; ``epdms`` has the human filter on) and ``nc_epdms``, ``ttc_epdms``, ``ep_epdms`` (the
        EPDMS versions), ``ddc_v1_1``, ``comfort_v2`` (C2 without history), ``ec_available``,
        ``epdms_unfiltered``, ``progress`` (m) and the open-loop keys of both conventions
    """
    plans = _check_plans(plans, "plans")
    if previous_plans is not None:
        previous_plans = _check_plans(previous_plans, "previous_plans")
        if previous_plans.shape != plans.shape:
            raise ValueError(f"previous_plans must have the shape of plans {plans.shape}, got {previous_plans.shape}")
    ctx = _SceneContext(scene, navsim_compat, references, route_lanes)
    results = []
    for g, plan in enumerate(plans):
        states = track_plan(scene, plan, navsim_compat)
        ec = None
        if previous_plans is not None:
            ec = extended_comfort(states, previous_plan_states(scene, previous_plans[g], navsim_compat))
        out = _metrics(ctx, states, ec)
        out.update(open_loop(scene, plan))
        results.append(out)
    return results


def reference_score(
    scene: Scene,
    plan: np.ndarray,
    previous_plan: np.ndarray | None = None,
    *,
    navsim_compat: bool = True,
    references: References = None,
    route_lanes: str = "roadblocks",
) -> dict[str, float]:
    """Score one ego-frame plan (8, 3) on one scene; see :func:`reference_score_batch`."""
    p = np.asarray(plan, dtype=np.float64)
    if p.shape != (N_PLAN, 3):
        raise ValueError(f"plan must have shape ({N_PLAN}, 3) (x, y, heading at 0.5 ... 4.0 s), got {p.shape}")
    prev = None
    if previous_plan is not None:
        prev = np.asarray(previous_plan, dtype=np.float64)
        if prev.shape != (N_PLAN, 3):
            raise ValueError(f"previous_plan must have shape ({N_PLAN}, 3), got {prev.shape}")
        prev = prev[None]
    return reference_score_batch(scene, p[None], prev, navsim_compat=navsim_compat, references=references,
                                 route_lanes=route_lanes)[0]  # fmt: skip


def reference_score_human(scene: Scene, navsim_compat: bool = True, route_lanes: str = "roadblocks") -> dict[str, float]:
    """The human trajectory's own sub-scores as the EPDMS human filter reads them (section 5): nc, dac, ddc, tlc,
    ep, ttc, lk, hc and its raw progress."""
    m = SceneMap(scene, route_lanes)
    return human_subscores(scene, m, truth_observation(scene, m, "epdms"), navsim_compat)


def reference_score_states(
    scene: Scene,
    states: np.ndarray,
    *,
    navsim_compat: bool = True,
    references: References = None,
    route_lanes: str = "roadblocks",
) -> dict[str, float]:
    """Closed-loop scores of 41 world-frame rear-axle states used as they are, not tracked: (41, 4) ``x, y,
    heading, speed`` (the acceleration and yaw rate taken by ``np.gradient``). EC is unavailable; the other keys
    are those of :func:`reference_score_batch` without the open-loop ones."""
    s = np.asarray(states, dtype=np.float64)
    if s.ndim != 2 or s.shape[0] != N_STATES or s.shape[1] < 4 or not np.all(np.isfinite(s[:, :4])):
        raise ValueError(f"states must be finite, of shape ({N_STATES}, 4) (x, y, heading, speed), got {s.shape}")
    full = np.zeros((N_STATES, N_COLUMNS))
    full[:, [X, Y, HEADING, SPEED]] = s[:, :4]
    full[:, ACCEL] = np.gradient(s[:, 3], DT)
    full[:, YAW_RATE] = np.gradient(np.unwrap(s[:, 2]), DT)
    full[:, YAW_ACCEL] = np.gradient(full[:, YAW_RATE], DT)
    return _metrics(_SceneContext(scene, navsim_compat, references, route_lanes), full, None)
