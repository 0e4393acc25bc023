"""The public scoring API: :func:`score`, its flat core :func:`score_flat`, :func:`score_human`,
:func:`score_states`, :func:`track_plans` and :class:`Scorer`.

Every function takes ``navsim_compat``: True (the default) reproduces NAVSIM's released code, its known quirks
included (docs/scoring.md section 5.1), so that numbers are comparable with published NAVSIM results; False
gives the corrected behaviour (nuPlan's speed-profile fit, the EPDMS rule for PDMS's EP, the scene's yaw rate
and a matching steering angle at t = 0), to be reported as such.

Every scoring function also takes ``route_lanes``, the on-route lanes that DDC, TLC and PDM-Closed read
(docs/scoring.md section 3, :mod:`rtw_drive.scoring.route_lanes`): ``"roadblocks"`` (the default, NAVSIM's rule:
the followed lanes, the same-direction lanes beside them and the connectors joining them) or ``"listed"``
(``scene.route_lane_ids`` alone, as the conformance fixtures handed scenes to NAVSIM).
"""

from __future__ import annotations

import gc
from collections.abc import Sequence

import numpy as np

from rtw_drive import METRIC_KEYS
from rtw_drive.scenes.scene import N_PLAN, N_STATES, Scene
from rtw_drive.scoring.aggregation import EXTRA_KEYS, apply_invalid, epdms_sub_scores, finish_scores, result_keys
from rtw_drive.scoring.batch import (
    Batch,
    check_on_invalid,
    get_batch,
    pool_caches,
    sanitize,
    states_from_xyhv,
    to_world,
)
from rtw_drive.scoring.cache import (
    SceneCache,
    get_cache,
    reference_progress,
    stored_caches,
    track_scene_plans,
)
from rtw_drive.scoring.metrics import aggregate, open_loop
from rtw_drive.scoring.passes import extended_comfort_pass, history_comfort_pass, open_loop_into, score_batch
from rtw_drive.scoring.route_lanes import DEFAULT_ROUTE_LANES, check_route_lanes
from rtw_drive.scoring.tracking import N_STATE_FIELDS, track


def _check_compat(navsim_compat: bool) -> bool:
    if not isinstance(navsim_compat, (bool, np.bool_)):
        raise ValueError(f"navsim_compat must be True or False, got {navsim_compat!r}")
    return bool(navsim_compat)


def score_flat(
    scenes: Sequence[Scene],
    plans: np.ndarray,
    scene_index: np.ndarray,
    *,
    on_invalid: str = "raise",
    previous_plans: np.ndarray | None = None,
    navsim_compat: bool = True,
    references: Sequence[np.ndarray | None] | None = None,
    route_lanes: str = DEFAULT_ROUTE_LANES,
) -> dict[str, np.ndarray]:
    """Score N plans, each against its own scene (the flat core of :func:`score`).

    :param scenes: the scenes
    :param plans: (N, 8, 3) ego-frame plans
    :param scene_index: (N,) index into ``scenes`` for each plan
    :param on_invalid: "raise" (ValueError on NaN / inf) or "zero" (score 0 and ``invalid`` = 1)
    :param previous_plans: optional (N, 8, 3) plans made 0.5 s earlier (for EC); rows with NaN mean "none"
    :param navsim_compat: True (default) reproduces NAVSIM, its quirks included; False the corrected rules
    :param references: optional reference trajectories for EP, one entry per scene (see :func:`score`)
    :param route_lanes: the on-route lanes of DDC, TLC and PDM-Closed: "roadblocks" (default) or "listed"
        (see :func:`score`)
    :return: every key of ``rtw_drive.METRIC_KEYS`` plus the extras, each an (N,) float array
    """
    check_on_invalid(on_invalid)
    navsim_compat = _check_compat(navsim_compat)
    route_lanes = check_route_lanes(route_lanes)
    plans = np.asarray(plans, dtype=np.float64)
    if plans.ndim != 3 or plans.shape[1:] != (N_PLAN, 3):
        raise ValueError(f"plans must have shape (N, {N_PLAN}, 3), got {plans.shape}")
    scene_index = np.asarray(scene_index)
    if scene_index.shape != (len(plans),) or (len(plans) and not np.issubdtype(scene_index.dtype, np.integer)):
        raise ValueError(f"scene_index must be an integer array of shape ({len(plans)},), got {scene_index.shape}")
    if len(plans) and (scene_index.min() < 0 or scene_index.max() >= len(scenes)):
        raise ValueError(
            f"scene_index values must be in [0, {len(scenes)}), got range [{scene_index.min()}, {scene_index.max()}]"
        )
    plans, invalid = sanitize(plans, on_invalid)
    used, cidx = np.unique(scene_index, return_inverse=True)
    caches = [get_cache(scenes[i], route_lanes) for i in used]
    refs = reference_progress(caches, used, references, len(scenes), navsim_compat)
    # The scorer creates few but short-lived shapely objects; a cyclic-GC pass over everything the caches
    # hold would cost more than the scoring itself, so collection waits until the call returns.
    gc_enabled = gc.isenabled()
    gc.disable()
    try:
        return _score_core(caches, cidx.astype(np.int64).reshape(-1), plans, invalid, previous_plans, navsim_compat, refs)
    finally:
        if gc_enabled:
            gc.enable()


def _human_table(batch: Batch, cidx: np.ndarray, navsim_compat: bool) -> dict[str, np.ndarray]:
    return {k: batch.take_variant(f"human:{k}", cidx, navsim_compat) for k in aggregate.FILTERED_KEYS}


def _track(batch: Batch, cidx: np.ndarray, plans: np.ndarray, navsim_compat: bool) -> tuple[np.ndarray, np.ndarray]:
    poses = batch.take("pose", cidx)
    init = batch.take_variant("init", cidx, navsim_compat)
    world = to_world(poses[:, None, :], plans)
    states = track(world, poses, init[:, 0], init[:, 1], init[:, 2], init[:, 3], navsim_compat=navsim_compat)
    return states, poses


def _score_states_core(batch: Batch, cidx: np.ndarray, states: np.ndarray, ec: np.ndarray, ec_available: np.ndarray,
                       navsim_compat: bool, plan_refs: tuple[np.ndarray, np.ndarray] | None = None,
                       ) -> dict[str, np.ndarray]:  # fmt: skip
    raw = score_batch(batch, cidx, states)
    hc = history_comfort_pass(batch, cidx, states)
    if plan_refs is None:  # the scenes' own PDM-Closed references; else given ones per plan (reference_progress)
        ref_p = batch.take_variant("ref_pdms", cidx, navsim_compat)
        ref_e = batch.take_variant("ref_epdms", cidx, navsim_compat)
    else:
        ref_p, ref_e = plan_refs
    out = finish_scores(raw, ref_p, ref_e, hc, ec, ec_available, navsim_compat)
    out["epdms"] = aggregate.filtered_epdms(epdms_sub_scores(out), _human_table(batch, cidx, navsim_compat), ec_available)
    return out


def _score_core(caches: list[SceneCache], cidx: np.ndarray, plans: np.ndarray, invalid: np.ndarray,
                previous_plans: np.ndarray | None, navsim_compat: bool,
                refs: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, np.ndarray]:  # fmt: skip
    n = len(plans)
    if n == 0:
        return {k: np.zeros(0) for k in result_keys()}
    batch, rows = get_batch(caches, navsim_compat)
    plan_refs = None if refs is None else (refs[0][cidx], refs[1][cidx])
    cidx = rows[cidx]  # from here on, rows of the batch
    states, poses = _track(batch, cidx, plans, navsim_compat)
    ec, ec_available = extended_comfort_pass(batch, cidx, states, previous_plans, navsim_compat)
    out = _score_states_core(batch, cidx, states, ec, ec_available, navsim_compat, plan_refs)
    open_loop_into(out, batch, caches, cidx, plans, poses)
    apply_invalid(out, invalid)
    return out


def score(
    scenes: Sequence[Scene] | Scene,
    plans: np.ndarray,
    *,
    on_invalid: str = "raise",
    previous_plans: np.ndarray | None = None,
    navsim_compat: bool = True,
    references: Sequence[np.ndarray | None] | np.ndarray | None = None,
    route_lanes: str = DEFAULT_ROUTE_LANES,
) -> dict[str, np.ndarray]:
    """Score G plans for each of S scenes, or G plans of one scene.

    :param scenes: S scenes, or one :class:`~rtw_drive.Scene`
    :param plans: (S, G, 8, 3) ego-frame plans (poses at 0.5 s ... 4.0 s); (G, 8, 3) for one scene
    :param on_invalid: "raise" (default: ValueError on NaN / inf) or "zero" (score 0, ``invalid`` = 1)
    :param previous_plans: optional plans made 0.5 s earlier (for EC), the shape of ``plans``
    :param navsim_compat: True (default) reproduces NAVSIM, its quirks included (docs/scoring.md section 5.1);
        False the corrected rules
    :param references: optional reference trajectories for EP instead of the scenes' own PDM-Closed ones
        (docs/scoring.md section 4): one entry per scene, None (the scene's own) or a (K, 41, 3) array of
        world-frame rear-axle poses at t = 0, 0.1, ..., 4 s; K = 1 is the reference itself, K > 1 candidates that
        PDM-Closed's selection picks from (per version, against its forecast). Either way the reference is tracked
        from the ego state and scored on the scene's future like a plan. For one scene: None or one array.
        Results are kept on the scene's cache per content, so repeated calls with the same arrays are cheap
    :param route_lanes: the on-route lanes that DDC, TLC and PDM-Closed (starting lane, red connectors) read
        (docs/scoring.md section 3): "roadblocks" (default; NAVSIM's rule: the followed lanes
        ``scene.route_lane_ids``, the lanes beside them running the same way, and the connectors joining such
        lanes, so a lane change into a same-direction lane is no DDC violation) or "listed"
        (``scene.route_lane_ids`` only, how the conformance fixtures handed scenes to NAVSIM)
    :return: every key of ``rtw_drive.METRIC_KEYS`` plus extras (``nc_epdms``, ``ep_epdms``, ``ttc_epdms``,
        ``ddc_v1_1``, ``comfort_v2``, ``epdms_unfiltered``, ``progress``, ``ec_available``, ``invalid``,
        per-convention open-loop keys), each (S, G), or (G,) for one scene
    """
    check_on_invalid(on_invalid)
    check_route_lanes(route_lanes)
    if isinstance(scenes, Scene):
        plans = np.asarray(plans, dtype=np.float64)
        if plans.ndim != 3 or plans.shape[1:] != (N_PLAN, 3):
            raise ValueError(f"plans must have shape (G, {N_PLAN}, 3) for one scene, got {plans.shape}")
        prev = None if previous_plans is None else np.asarray(previous_plans, dtype=np.float64)[None]
        refs = None if references is None else [references]
        out = score([scenes], plans[None], on_invalid=on_invalid, previous_plans=prev, navsim_compat=navsim_compat,
                    references=refs, route_lanes=route_lanes)  # fmt: skip
        return {k: v[0] for k, v in out.items()}
    s = len(scenes)
    plans = np.asarray(plans, dtype=np.float64)
    if plans.ndim != 4 or plans.shape[0] != s or plans.shape[2:] != (N_PLAN, 3):
        raise ValueError(f"plans must have shape (S, G, {N_PLAN}, 3) with S = len(scenes) = {s}, got {plans.shape}")
    g = plans.shape[1]
    prev = None
    if previous_plans is not None:
        prev = np.asarray(previous_plans, dtype=np.float64)
        if prev.shape != plans.shape:
            raise ValueError(f"previous_plans must have the shape of plans {plans.shape}, got {prev.shape}")
        prev = prev.reshape(s * g, N_PLAN, 3)
    flat = score_flat(scenes, plans.reshape(s * g, N_PLAN, 3), np.repeat(np.arange(s), g), on_invalid=on_invalid,
                      previous_plans=prev, navsim_compat=navsim_compat, references=references,
                      route_lanes=route_lanes)  # fmt: skip
    return {k: v.reshape(s, g) for k, v in flat.items()}


def score_human(
    scenes: Sequence[Scene], *, navsim_compat: bool = True, route_lanes: str = DEFAULT_ROUTE_LANES
) -> dict[str, np.ndarray]:
    """The human trajectory's scores per scene: its plan (``scene.human_plan``) scored as any plan, each (S,).

    Open-loop keys compare the human plan with itself (0 error). ``navsim_compat`` and ``route_lanes`` as in
    :func:`score`.
    """
    check_route_lanes(route_lanes)
    scenes = list(scenes)
    if not scenes:
        return {k: np.zeros(0) for k in (*METRIC_KEYS, *EXTRA_KEYS)}
    plans = np.stack([np.asarray(s.human_plan, dtype=np.float64) for s in scenes])
    out = score_flat(scenes, plans, np.arange(len(scenes)), navsim_compat=navsim_compat, route_lanes=route_lanes)
    out["endpoint_l1"] = np.zeros(len(scenes))
    for conv in open_loop.CONVENTIONS:
        for t in open_loop.HORIZONS_S:
            out[f"l2_{t}s_{conv}"] = np.zeros(len(scenes))
    for t in open_loop.HORIZONS_S:
        out[f"l2_{t}s"] = np.zeros(len(scenes))
    return out


def human_filter_input(
    scenes: Sequence[Scene], *, navsim_compat: bool = True, route_lanes: str = DEFAULT_ROUTE_LANES
) -> dict[str, np.ndarray]:
    """The human filter's input per scene (docs/scoring.md section 5): the human plan tracked and scored alone with
    the EPDMS rules (EP = HC = 1), keys ``nc, dac, ddc, tlc, ep, ttc, lk, hc``, each (S,); options as in
    :func:`score`."""
    navsim_compat = _check_compat(navsim_compat)
    route_lanes = check_route_lanes(route_lanes)
    rows = [get_cache(s, route_lanes).variant(navsim_compat).human for s in scenes]
    return {k: np.array([r[k] for r in rows], dtype=np.float64) for k in aggregate.FILTERED_KEYS}


def track_plans(scene: Scene, plans: np.ndarray, *, navsim_compat: bool = True) -> np.ndarray:
    """The tracked states the scorer scores: (G, 41, 9) for (G, 8, 3) ego-frame plans of one scene, in the layout
    of :mod:`rtw_drive.scoring.tracking` (x, y, heading, speed, acceleration, yaw rate, steering angle, steering
    rate, yaw acceleration), world frame."""
    navsim_compat = _check_compat(navsim_compat)
    plans = np.asarray(plans, dtype=np.float64)
    if plans.ndim != 3 or plans.shape[1:] != (N_PLAN, 3):
        raise ValueError(f"plans must have shape (G, {N_PLAN}, 3), got {plans.shape}")
    return track_scene_plans(get_cache(scene), plans, navsim_compat)


def score_states(
    scenes: Sequence[Scene],
    states: np.ndarray,
    scene_index: np.ndarray,
    *,
    navsim_compat: bool = True,
    route_lanes: str = DEFAULT_ROUTE_LANES,
) -> dict[str, np.ndarray]:
    """Closed-loop sub-scores of already-simulated states (no tracking), without EC (unavailable).

    :param scenes: the scenes
    :param states: (N, 41, 9) states in the layout of :mod:`rtw_drive.scoring.tracking` (x, y, heading, speed,
        acceleration, yaw rate, steering, steering rate, yaw acceleration), or (N, 41, 4) x, y, heading, speed
        (acceleration, yaw rate and yaw acceleration are then taken from finite differences)
    :param scene_index: (N,) scene of each row
    :param navsim_compat: which EP rule and which reference / human scores (see :func:`score`)
    :param route_lanes: the on-route lanes of DDC, TLC and PDM-Closed (see :func:`score`)
    :return: the closed-loop keys (nc ... epdms and their EPDMS variants, epdms_unfiltered, progress), each (N,)
    """
    navsim_compat = _check_compat(navsim_compat)
    route_lanes = check_route_lanes(route_lanes)
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 3 or states.shape[1] != N_STATES or states.shape[2] not in (4, N_STATE_FIELDS):
        raise ValueError(f"states must have shape (N, {N_STATES}, 4) or (N, {N_STATES}, {N_STATE_FIELDS}), got {states.shape}")
    if states.shape[2] == 4:
        states = np.stack([states_from_xyhv(s) for s in states]) if len(states) else np.zeros((0, N_STATES, N_STATE_FIELDS))
    used, cidx = np.unique(np.asarray(scene_index), return_inverse=True)
    cidx = cidx.astype(np.int64).reshape(-1)
    caches = [get_cache(scenes[i], route_lanes) for i in used]
    n = len(states)
    if n == 0:
        return {}
    batch, rows = get_batch(caches, navsim_compat)
    return _score_states_core(batch, rows[cidx], states, np.ones(n), np.zeros(n), navsim_compat)


def pool_scenes(scenes: Sequence[Scene], *, navsim_compat: bool = True, route_lanes: str = DEFAULT_ROUTE_LANES) -> int:
    """Put a scene set that will be scored again and again (a training set) into the scorer's scene pool now:
    every later call whose scenes are all pooled gathers no per-call view of them (docs/scoring.md section 10).
    The scorer pools the scenes it sees come back by itself after a few calls; this only saves those calls.
    Builds the scenes' caches and their ``navsim_compat`` variant first; returns the number of pooled scenes.

    :param scenes: the scenes (at most ``rtw_drive.scoring.batch.POOL_MAX_SCENES`` are kept, the last ones)
    :param navsim_compat: the variant to build (the pool serves a variant once every pooled scene has it)
    :param route_lanes: the caches' on-route lanes (see :func:`score`)
    """
    navsim_compat = _check_compat(navsim_compat)
    route_lanes = check_route_lanes(route_lanes)
    caches = [get_cache(s, route_lanes) for s in scenes]
    for c in caches:
        c.variant(navsim_compat)
    return pool_caches(caches)


class Scorer:
    """Holds scoring options; scenes keep their own caches (see :func:`get_cache`).

    :param on_invalid: "raise" or "zero" (see :func:`score`)
    :param navsim_compat: True (default) reproduces NAVSIM, its quirks included; False the corrected rules
    :param route_lanes: the on-route lanes of DDC, TLC and PDM-Closed: "roadblocks" (default) or "listed"
        (see :func:`score`)
    """

    def __init__(self, on_invalid: str = "raise", navsim_compat: bool = True, route_lanes: str = DEFAULT_ROUTE_LANES) -> None:
        check_on_invalid(on_invalid)
        self.on_invalid = on_invalid
        self.navsim_compat = _check_compat(navsim_compat)
        self.route_lanes = check_route_lanes(route_lanes)

    def prepare(self, scenes: Sequence[Scene], pool: bool = True) -> float:
        """Build the caches of the scenes now (for this scorer's ``navsim_compat`` and ``route_lanes``); returns the
        seconds it took for the parts not built before.

        :param scenes: the scenes
        :param pool: also put them into the scorer's scene pool (:func:`pool_scenes`)
        """
        total = 0.0
        for s in scenes:
            cache = stored_caches(s).get(self.route_lanes)
            if cache is None or self.navsim_compat not in cache.variants:
                before = 0.0 if cache is None else cache.build_seconds
                cache = get_cache(s, self.route_lanes)
                cache.variant(self.navsim_compat)
                total += cache.build_seconds - before
        if pool:
            pool_scenes(scenes, navsim_compat=self.navsim_compat, route_lanes=self.route_lanes)
        return float(total)

    def score(
        self, scenes: Sequence[Scene] | Scene, plans: np.ndarray, previous_plans: np.ndarray | None = None,
        references: Sequence[np.ndarray | None] | np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:  # fmt: skip
        return score(scenes, plans, on_invalid=self.on_invalid, previous_plans=previous_plans,
                     navsim_compat=self.navsim_compat, references=references, route_lanes=self.route_lanes)  # fmt: skip

    def score_flat(
        self, scenes: Sequence[Scene], plans: np.ndarray, scene_index: np.ndarray, previous_plans: np.ndarray | None = None,
        references: Sequence[np.ndarray | None] | None = None,
    ) -> dict[str, np.ndarray]:  # fmt: skip
        return score_flat(scenes, plans, scene_index, on_invalid=self.on_invalid, previous_plans=previous_plans,
                          navsim_compat=self.navsim_compat, references=references,
                          route_lanes=self.route_lanes)  # fmt: skip

    def human(self, scenes: Sequence[Scene]) -> dict[str, np.ndarray]:
        return score_human(scenes, navsim_compat=self.navsim_compat, route_lanes=self.route_lanes)
