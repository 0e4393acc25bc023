"""Suites and seeds: suite sizes, the disjoint seed lists, the scene-type shares, and the random stream
each (suite, seed) pair draws from (the determinism rules are in :mod:`rtw_drive.scenes.generator`).
"""

from __future__ import annotations

import zlib
from bisect import bisect_right
from itertools import accumulate

import numpy as np

#: Number of scenes per suite.
SUITES: dict[str, int] = {"train": 4096, "navtest": 1024, "navhard": 512}
#: First seed of each suite: the seed lists are disjoint (train 0..4095, navtest 10000..11023, ...).
_SEED_BASE: dict[str, int] = {"train": 0, "navtest": 10_000, "navhard": 20_000}

#: Scene-type shares: "standard" for train / navtest, "hard" for navhard (rationale in docs/scenes.md).
SCENE_SHARES: dict[str, dict[str, float]] = {
    "standard": {
        "road_free": 0.04,
        "road_lead_cruising": 0.12,
        "road_lead_braking": 0.09,
        "road_lead_stopped": 0.05,
        "road_slower_beside": 0.06,
        "road_cut_in": 0.07,
        "intersection_straight": 0.11,
        "intersection_left": 0.09,
        "intersection_right": 0.08,
        "crosswalk": 0.10,
        "static_obstacle": 0.10,
        "merge": 0.09,
    },
    "hard": {
        "road_free": 0.0,
        "road_lead_cruising": 0.0,
        "road_lead_braking": 0.10,
        "road_lead_stopped": 0.06,
        "road_slower_beside": 0.0,
        "road_cut_in": 0.12,
        "intersection_straight": 0.10,
        "intersection_left": 0.20,
        "intersection_right": 0.08,
        "crosswalk": 0.12,
        "static_obstacle": 0.10,
        "merge": 0.12,
    },
}
SCENE_TYPES: tuple[str, ...] = tuple(SCENE_SHARES["standard"])
_SHARE_P = {name: [shares[k] for k in SCENE_TYPES] for name, shares in SCENE_SHARES.items()}


def _check_suite(suite: str) -> None:
    if suite not in SUITES:
        raise ValueError(f"suite: unknown suite {suite!r}, expected one of {list(SUITES)}")


def suite_seeds(suite: str) -> np.ndarray:
    """The seed list of a suite (disjoint between suites), int64 array of length ``SUITES[suite]``."""
    _check_suite(suite)
    base = _SEED_BASE[suite]
    return np.arange(base, base + SUITES[suite], dtype=np.int64)


class _Stream:
    """A scene's random stream: PCG64 doubles drawn in blocks and handed out one by one.

    Scenes draw a few hundred scalars; numpy's per-call overhead would dominate generation, so the
    usual ``Generator`` methods are re-implemented on a block of ``random()`` values (same order of
    draws, same values on every machine).
    """

    __slots__ = ("_buf", "_gen", "_i")

    def __init__(self, gen: np.random.Generator) -> None:
        self._gen = gen
        self._buf: list[float] = []
        self._i = 0

    def random(self, size: int | None = None):
        if size is not None:
            return np.array([self.random() for _ in range(size)])
        i = self._i
        try:
            u = self._buf[i]
        except IndexError:
            self._buf = self._gen.random(256).tolist()
            u, i = self._buf[0], 0
        self._i = i + 1
        return u

    def uniform(self, low: float = 0.0, high: float = 1.0) -> float:
        i = self._i
        try:
            u = self._buf[i]
        except IndexError:
            return low + (high - low) * self.random()
        self._i = i + 1
        return low + (high - low) * u

    def integers(self, low: int, high: int) -> int:
        """An integer in [low, high)."""
        return low + min(int(self.random() * (high - low)), high - low - 1)

    def choice(self, options, p=None):
        if isinstance(options, int):
            options = range(options)
        if p is None:
            return options[min(int(self.random() * len(options)), len(options) - 1)]
        c = list(accumulate(float(x) for x in p))  # sequential sums, as np.cumsum
        return options[min(bisect_right(c, self.random() * c[-1]), len(options) - 1)]


def _rng(suite: str, seed: int) -> _Stream:
    seq = np.random.SeedSequence([zlib.crc32(suite.encode("utf-8")), int(seed) & 0xFFFFFFFF, int(seed) >> 32])
    return _Stream(np.random.Generator(np.random.PCG64(seq)))
