"""The public scoring API: :func:`score`, its flat core :func:`score_flat`, :func:`score_human`,
:func:`score_states` and :class:`Scorer`.
"""

from __future__ import annotations

import gc
from collections.abc import Sequence

import numpy as np

from rtw_drive import METRIC_KEYS
from rtw_drive.scenes.scene import N_PLAN, N_STATES, Scene
from rtw_drive.scoring.aggregation import EXTRA_KEYS, _apply_invalid, _comfort_inputs, _empty_keys, _epdms_sub, _finish
from rtw_drive.scoring.batch import _Batch, _check_on_invalid, _get_batch, _sanitize, _states_from_human, _to_world
from rtw_drive.scoring.cache import _CACHE_KEY, SceneCache, _fingerprint, get_cache
from rtw_drive.scoring.metrics import (
    aggregate,
    comfort,
    open_loop,
)
from rtw_drive.scoring.passes import _extended_comfort, _open_loop_into, _score_batch
from rtw_drive.scoring.tracking import (
    N_STATE_FIELDS,
    track,
)


def score_flat(
    scenes: Sequence[Scene],
    plans: np.ndarray,
    scene_index: np.ndarray,
    *,
    on_invalid: str = "raise",
    previous_plans: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Score N plans, each against its own scene (the flat core of :func:`score`).

    :param scenes: the scenes
    :param plans: (N, 8, 3) ego-frame plans
    :param scene_index: (N,) index into ``scenes`` for each plan
    :param on_invalid: "raise" (ValueError on NaN / inf) or "zero" (score 0 and ``invalid`` = 1)
    :param previous_plans: optional (N, 8, 3) plans made 0.5 s earlier (for EC); rows with NaN mean "none"
    :return: every key of ``rtw_drive.METRIC_KEYS`` plus the extras, each an (N,) float array
    """
    _check_on_invalid(on_invalid)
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
    plans, invalid = _sanitize(plans, on_invalid)
    used, cidx = np.unique(scene_index, return_inverse=True)
    caches = [get_cache(scenes[i]) for i in used]
    # The scorer creates few but short-lived shapely objects; a cyclic-GC pass over everything the caches
    # hold would cost more than the scoring itself, so collection waits until the call returns.
    gc_enabled = gc.isenabled()
    gc.disable()
    try:
        return _score_core(caches, cidx.astype(np.int64).reshape(-1), plans, invalid, previous_plans)
    finally:
        if gc_enabled:
            gc.enable()


def _human_table(batch: _Batch, cidx: np.ndarray) -> dict[str, np.ndarray]:
    return {k: batch.take(f"human:{k}", cidx) for k in aggregate.EPDMS_KEYS}


def _score_core(caches: list[SceneCache], cidx: np.ndarray, plans: np.ndarray, invalid: np.ndarray,
                previous_plans: np.ndarray | None) -> dict[str, np.ndarray]:  # fmt: skip
    n = len(plans)
    if n == 0:
        return {k: np.zeros(0) for k in _empty_keys()}
    batch = _get_batch(caches)
    poses = batch.take("pose", cidx)
    init = batch.take("init", cidx)
    world = _to_world(poses[:, None, :], plans)
    states = track(world, poses, init[:, 0], init[:, 1], init[:, 2], init[:, 3])
    raw = _score_batch(batch, cidx, states)
    best = batch.take("best_progress", cidx)
    best_e = batch.take("best_progress_epdms", cidx)
    lon, lat, head = _comfort_inputs(states)
    sig = comfort.comfort_signals(lon, lat, head)
    c = comfort.is_comfortable(sig).astype(np.float64)
    hc = comfort.history_comfort(
        batch.take("past_lon", cidx),
        batch.take("past_lat", cidx),
        batch.take("past_heading", cidx),
        lon,
        lat,
        head,
    )
    ec, ec_available = _extended_comfort(batch, cidx, sig, previous_plans)
    out = _finish(raw, best, best_e, hc, ec, c)
    out["epdms"] = aggregate.filtered_epdms(_epdms_sub(out), _human_table(batch, cidx))
    out["ec_available"] = ec_available
    _open_loop_into(out, batch, caches, cidx, plans, poses)
    _apply_invalid(out, invalid)
    return out


def score(
    scenes: Sequence[Scene],
    plans: np.ndarray,
    *,
    on_invalid: str = "raise",
    previous_plans: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Score G plans for each of S scenes.

    :param scenes: S scenes
    :param plans: (S, G, 8, 3) ego-frame plans (poses at 0.5 s ... 4.0 s)
    :param on_invalid: "raise" (default: ValueError on NaN / inf) or "zero" (score 0, ``invalid`` = 1)
    :param previous_plans: optional (S, G, 8, 3) plans made 0.5 s earlier (for EC)
    :return: every key of ``rtw_drive.METRIC_KEYS`` plus extras (``ec_available``, ``invalid``, ``progress``,
        ``ep_epdms``, ``ttc_epdms``, ``epdms_unfiltered``, per-convention open-loop keys), each (S, G)
    """
    _check_on_invalid(on_invalid)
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
                      previous_plans=prev)  # fmt: skip
    return {k: v.reshape(s, g) for k, v in flat.items()}


def score_human(scenes: Sequence[Scene]) -> dict[str, np.ndarray]:
    """The human trajectory's scores per scene (41 states scored directly, no tracking), each (S,).

    Open-loop keys compare the human plan with itself (0 error); its collision keys are its own overlaps.
    """
    rows = []
    for scene in scenes:
        cache = get_cache(scene)
        row = dict(cache.human)
        row["endpoint_l1"] = 0.0
        for t in open_loop.HORIZONS_S:
            row[f"l2_{t}s"] = 0.0
        col = open_loop.collision_rates(cache.human_ol_collide[None], np.ones((1, N_PLAN), dtype=bool), "uniad")
        for k, v in col.items():
            row[k] = float(v[0])
        row["ec_available"], row["invalid"] = 0.0, 0.0
        rows.append(row)
    keys = rows[0].keys() if rows else (*METRIC_KEYS, *EXTRA_KEYS)
    return {k: np.array([r.get(k, np.nan) for r in rows], dtype=np.float64) for k in keys}


def score_states(scenes: Sequence[Scene], states: np.ndarray, scene_index: np.ndarray) -> dict[str, np.ndarray]:
    """Closed-loop sub-scores of already-simulated states (no tracking), without EC (= 1).

    :param scenes: the scenes
    :param states: (N, 41, 9) states in the layout of :mod:`rtw_drive.scoring.tracking` (x, y, heading, speed,
        acceleration, yaw rate, ...), or (N, 41, 4) x, y, heading, speed (acceleration and yaw rate are then
        taken from finite differences, as for the human trajectory)
    :param scene_index: (N,) scene of each row
    :return: the closed-loop keys (nc ... epdms, ep_epdms, ttc_epdms, epdms_unfiltered, progress), each (N,)
    """
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 3 or states.shape[1] != N_STATES or states.shape[2] not in (4, N_STATE_FIELDS):
        raise ValueError(f"states must have shape (N, {N_STATES}, 4) or (N, {N_STATES}, {N_STATE_FIELDS}), got {states.shape}")
    if states.shape[2] == 4:
        states = np.stack([_states_from_human(s) for s in states]) if len(states) else np.zeros((0, N_STATES, N_STATE_FIELDS))
    used, cidx = np.unique(np.asarray(scene_index), return_inverse=True)
    cidx = cidx.astype(np.int64).reshape(-1)
    caches = [get_cache(scenes[i]) for i in used]
    n = len(states)
    if n == 0:
        return {}
    batch = _get_batch(caches)
    raw = _score_batch(batch, cidx, states)
    best = batch.take("best_progress", cidx)
    best_e = batch.take("best_progress_epdms", cidx)
    lon, lat, head = _comfort_inputs(states)
    c = comfort.comfort(lon, lat, head)
    hc = comfort.history_comfort(
        batch.take("past_lon", cidx),
        batch.take("past_lat", cidx),
        batch.take("past_heading", cidx),
        lon,
        lat,
        head,
    )
    out = _finish(raw, best, best_e, hc, np.ones(n), c)
    out["epdms"] = aggregate.filtered_epdms(_epdms_sub(out), _human_table(batch, cidx))
    return out


class Scorer:
    """Holds scoring options; scenes keep their own caches (see :func:`get_cache`).

    :param on_invalid: "raise" or "zero" (see :func:`score`)
    """

    def __init__(self, on_invalid: str = "raise") -> None:
        _check_on_invalid(on_invalid)
        self.on_invalid = on_invalid

    def prepare(self, scenes: Sequence[Scene]) -> float:
        """Build the caches of the scenes now; returns the seconds it took for the ones not built before."""
        fresh = [s for s in scenes if s.__dict__.get(_CACHE_KEY, (None,))[0] != _fingerprint(s)]
        return float(sum(get_cache(s).build_seconds for s in fresh))

    def score(
        self, scenes: Sequence[Scene], plans: np.ndarray, previous_plans: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        return score(scenes, plans, on_invalid=self.on_invalid, previous_plans=previous_plans)

    def score_flat(
        self, scenes: Sequence[Scene], plans: np.ndarray, scene_index: np.ndarray, previous_plans: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        return score_flat(scenes, plans, scene_index, on_invalid=self.on_invalid, previous_plans=previous_plans)

    def human(self, scenes: Sequence[Scene]) -> dict[str, np.ndarray]:
        return score_human(scenes)
