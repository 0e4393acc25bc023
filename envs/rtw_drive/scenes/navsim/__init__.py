"""NAVSIM's own data: metric caches as :class:`~rtw_drive.Scene`\\ s, and a batched drop-in PDM score.

- :func:`load_metric_caches` / :func:`load_metric_cache`: cache root, metadata CSV, list of pickles or one pickle
  -> scenes (no NAVSIM or nuPlan install; a restricted unpickler, :mod:`~rtw_drive.scenes.navsim.unpickler`);
- :func:`navsim_pdm_score`: NAVSIM-style ego-frame trajectories of N tokens -> NAVSIM's result columns per row,
  scenes loaded once and kept (:class:`NavsimScorer`).

See docs/navsim.md.
"""

from rtw_drive.scenes.navsim.convert import VERSIONS, CacheFormatError, cache_to_scene, detect_version
from rtw_drive.scenes.navsim.loader import MetricCacheError, load_metric_cache, load_metric_caches, resolve_paths
from rtw_drive.scenes.navsim.pdm_score import COLUMNS, NavsimScorer, navsim_pdm_score
from rtw_drive.scenes.navsim.unpickler import CacheUnpickler, UnsafePickleError

__all__ = [
    "COLUMNS",
    "VERSIONS",
    "CacheFormatError",
    "CacheUnpickler",
    "MetricCacheError",
    "NavsimScorer",
    "UnsafePickleError",
    "cache_to_scene",
    "detect_version",
    "load_metric_cache",
    "load_metric_caches",
    "navsim_pdm_score",
    "resolve_paths",
]
