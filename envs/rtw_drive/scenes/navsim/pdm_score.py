"""A batched drop-in for NAVSIM's ``pdm_score``: ego-frame trajectories of N tokens -> NAVSIM's result columns.

NAVSIM scores one trajectory per call and unpickles the token's metric cache each time; here the caches are
read once (:func:`~rtw_drive.scenes.navsim.load_metric_caches`), the scenes and their scoring caches stay in memory,
and any number of trajectories (repeats of a token allowed: a GRPO group) are scored in one vectorised call of
:func:`rtw_drive.scoring.score_flat`. The columns are NAVSIM's (docs/navsim.md):

- v1.1: ``no_at_fault_collisions, drivable_area_compliance, ego_progress, time_to_collision_within_bound, comfort,
  driving_direction_compliance, score`` (PDMS);
- v2: ``no_at_fault_collisions, drivable_area_compliance, driving_direction_compliance, traffic_light_compliance,
  ego_progress, time_to_collision_within_bound, lane_keeping, history_comfort, multiplicative_metrics_prod,
  score`` (EPDMS of one frame: EC's weight dropped, as NAVSIM aggregates a frame without a previous one), with the
  human filter on by default (a sub-score the human trajectory fails is 1 for the plan, as on NAVSIM's main).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np

from rtw_drive.scenes.navsim.loader import PathLike, _check_version, load_metric_caches
from rtw_drive.scenes.scene import N_PLAN, Scene

#: NAVSIM result column -> rtw_drive metric key, per version
COLUMNS: dict[str, dict[str, str]] = {
    "v1_1": {
        "no_at_fault_collisions": "nc",
        "drivable_area_compliance": "dac",
        "ego_progress": "ep",
        "time_to_collision_within_bound": "ttc",
        "comfort": "comfort",
        "driving_direction_compliance": "ddc_v1_1",
        "score": "pdms",
    },
    "v2": {
        "no_at_fault_collisions": "nc_epdms",
        "drivable_area_compliance": "dac",
        "driving_direction_compliance": "ddc",
        "traffic_light_compliance": "tlc",
        "ego_progress": "ep_epdms",
        "time_to_collision_within_bound": "ttc_epdms",
        "lane_keeping": "lk",
        "history_comfort": "hc",
    },
}
#: the human filter's keys (rtw_drive names of the human's own sub-scores) per v2 column
_HUMAN_KEYS = {
    "no_at_fault_collisions": "nc",
    "drivable_area_compliance": "dac",
    "driving_direction_compliance": "ddc",
    "traffic_light_compliance": "tlc",
    "ego_progress": "ep",
    "time_to_collision_within_bound": "ttc",
    "lane_keeping": "lk",
    "history_comfort": "hc",
}


class NavsimScorer:
    """Metric caches loaded once, scored many times: ``scorer(trajectories, tokens)`` -> NAVSIM's columns.

    :param caches_or_paths: what :func:`~rtw_drive.scenes.navsim.load_metric_caches` takes (cache root, metadata
        CSV, pickle paths, one pickle) or already imported scenes
    :param version: "auto" (default: the caches' own version; all must agree), "v1_1" or "v2"
    :param human_filter: v2 only: apply NAVSIM's human filter (default True)
    :param cache_dir: the on-disk scene cache of :func:`~rtw_drive.scenes.navsim.load_metric_caches`
    :param navsim_compat: the scorer's NAVSIM quirks (default True, as NAVSIM); see :func:`rtw_drive.score`
    """

    def __init__(
        self,
        caches_or_paths: PathLike | Sequence[PathLike] | Sequence[Scene],
        *,
        version: str = "auto",
        human_filter: bool = True,
        cache_dir: PathLike | bool | None = None,
        navsim_compat: bool = True,
    ) -> None:
        version = _check_version(version)
        items = None if isinstance(caches_or_paths, (str, os.PathLike)) else list(caches_or_paths)
        if items is not None and items and all(isinstance(s, Scene) for s in items):
            self.scenes: list[Scene] = items
        else:
            self.scenes = load_metric_caches(caches_or_paths, version=version, cache_dir=cache_dir)  # type: ignore[arg-type]
        found = {s.metadata.get("version") for s in self.scenes}
        if version == "auto":
            if len(found) != 1 or None in found:
                raise ValueError(f"version: the caches hold versions {sorted(map(str, found))}; pass version='v1_1' or 'v2'")
            version = found.pop()
        self.version = version
        self.human_filter = bool(human_filter)
        self.navsim_compat = bool(navsim_compat)
        self.index = {s.scene_id: i for i, s in enumerate(self.scenes)}
        self._human: dict[str, np.ndarray] | None = None

    @property
    def tokens(self) -> list[str]:
        return [s.scene_id for s in self.scenes]

    def columns(self) -> list[str]:
        """The result columns of this version (besides ``token``)."""
        cols = list(COLUMNS[self.version])
        return cols if self.version == "v1_1" else [*cols, "multiplicative_metrics_prod", "score"]

    def _scene_index(self, tokens: Sequence[str] | None, n: int) -> np.ndarray:
        if tokens is None:
            if n != len(self.scenes):
                raise ValueError(
                    f"tokens: needed unless there is one trajectory per scene ({len(self.scenes)}), got {n} trajectories"
                )
            return np.arange(n)
        tokens = [str(t) for t in tokens]
        if len(tokens) != n:
            raise ValueError(f"tokens: expected {n} tokens (one per trajectory), got {len(tokens)}")
        missing = [t for t in tokens if t not in self.index]
        if missing:
            raise KeyError(f"tokens: {len(missing)} unknown token(s), e.g. {missing[0]!r} (not among the loaded caches)")
        return np.array([self.index[t] for t in tokens], dtype=np.int64)

    def __call__(
        self, trajectories: np.ndarray | Mapping[str, np.ndarray], tokens: Sequence[str] | None = None
    ) -> dict[str, np.ndarray]:
        """Score trajectories; see :func:`navsim_pdm_score`."""
        from rtw_drive.scoring import score_flat

        if isinstance(trajectories, Mapping):
            if tokens is not None:
                raise ValueError("tokens: not allowed when trajectories is a mapping token -> poses")
            tokens, arrays = [], []
            for tok, poses in trajectories.items():
                p = np.asarray(poses, dtype=np.float64)
                p = p[None] if p.ndim == 2 else p
                tokens += [str(tok)] * len(p)
                arrays.append(p)
            trajectories = np.concatenate(arrays) if arrays else np.zeros((0, N_PLAN, 3))
        plans = np.asarray(trajectories, dtype=np.float64)
        if plans.ndim != 3 or plans.shape[1:] != (N_PLAN, 3):
            raise ValueError(f"trajectories must have shape (N, {N_PLAN}, 3) (ego-frame x, y, heading at 0.5 ... 4.0 s), "
                             f"got {plans.shape}")  # fmt: skip
        idx = self._scene_index(tokens, len(plans))
        raw = score_flat(self.scenes, plans, idx, navsim_compat=self.navsim_compat)
        out: dict[str, np.ndarray] = {"token": np.array([self.scenes[i].scene_id for i in idx], dtype=object)}
        for col, key in COLUMNS[self.version].items():
            out[col] = raw[key].astype(np.float64)
        if self.version == "v2":
            if self.human_filter:
                human = self._human_table()
                for col, key in _HUMAN_KEYS.items():
                    out[col] = np.where(human[key][idx] == 0.0, 1.0, out[col])
                out["score"] = raw["epdms"]
            else:
                out["score"] = raw["epdms_unfiltered"]
            prod = np.ones(len(plans))
            for col in list(COLUMNS["v2"])[:4]:
                prod = prod * out[col]
            out["multiplicative_metrics_prod"] = prod
            out = {k: out[k] for k in ["token", *self.columns()]}
        return out

    def _human_table(self) -> dict[str, np.ndarray]:
        if self._human is None:
            from rtw_drive.scoring.api import human_filter_input

            self._human = human_filter_input(self.scenes, navsim_compat=self.navsim_compat)
        return self._human


_SCORERS: dict[tuple, NavsimScorer] = {}
_KEEP = 4


def _key(caches_or_paths, version: str, human_filter: bool, cache_dir, navsim_compat: bool) -> tuple | None:
    """The kept scorer's key: the given path(s) as written, with the options (None for given scenes)."""
    if isinstance(caches_or_paths, (str, os.PathLike)):
        paths: tuple = (os.fspath(caches_or_paths),)
    elif isinstance(caches_or_paths, Sequence) and all(isinstance(p, (str, os.PathLike)) for p in caches_or_paths):
        paths = tuple(os.fspath(p) for p in caches_or_paths)
    else:
        return None
    return paths, version, human_filter, str(cache_dir), navsim_compat


def navsim_pdm_score(
    caches_or_paths: PathLike | Sequence[PathLike] | Sequence[Scene] | NavsimScorer,
    trajectories: np.ndarray | Mapping[str, np.ndarray],
    tokens: Sequence[str] | None = None,
    *,
    version: str = "auto",
    human_filter: bool = True,
    cache_dir: PathLike | bool | None = None,
    navsim_compat: bool = True,
) -> dict[str, np.ndarray]:
    """NAVSIM's PDM score of N trajectories in one call, without NAVSIM: a batched drop-in for ``pdm_score``.

    The caches are read on the first call and kept (per path argument as given, version and options; the last few
    stay in memory), so later calls only score. To re-read changed files, make a :class:`NavsimScorer`.

    :param caches_or_paths: a cache root, metadata CSV, list of pickles or one pickle (see
        :func:`~rtw_drive.scenes.navsim.load_metric_caches`), imported scenes, or a :class:`NavsimScorer`
    :param trajectories: (N, 8, 3) NAVSIM-style poses (x, y, heading at 0.5 ... 4.0 s in the ego's rear-axle frame
        at t = 0), or a mapping token -> (G, 8, 3) (or (8, 3)) poses
    :param tokens: (N,) the token of each trajectory, repeats allowed (a GRPO group); may be omitted when there is
        one trajectory per loaded cache, in load order
    :param version: "auto" (the caches' own), "v1_1" (PDMS) or "v2" (EPDMS)
    :param human_filter: v2: NAVSIM's human filter (default True)
    :param cache_dir: the on-disk scene cache (see :func:`~rtw_drive.scenes.navsim.load_metric_caches`)
    :param navsim_compat: True (default) reproduces NAVSIM's quirks (docs/scoring.md section 5.1)
    :return: ``token`` and NAVSIM's result columns, each an (N,) array, row i for trajectory i
        (``pandas.DataFrame(result)`` gives NAVSIM's table)
    """
    if isinstance(caches_or_paths, NavsimScorer):
        return caches_or_paths(trajectories, tokens)
    key = _key(caches_or_paths, version, bool(human_filter), cache_dir, bool(navsim_compat))
    scorer = _SCORERS.pop(key, None) if key is not None else None
    if scorer is None:
        scorer = NavsimScorer(caches_or_paths, version=version, human_filter=human_filter, cache_dir=cache_dir,
                              navsim_compat=navsim_compat)  # fmt: skip
    if key is not None:
        _SCORERS[key] = scorer  # most recently used last
        while len(_SCORERS) > _KEEP:
            _SCORERS.pop(next(iter(_SCORERS)))
    return scorer(trajectories, tokens)
