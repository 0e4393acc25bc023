""":func:`make_scene` and :func:`make_scenes`: a (suite, seed) pair draws its scene type, the type's builder
fills a :class:`~rtw_drive.scenes.generator.context._Ctx`, and the assembly turns it into a scene.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rtw_drive.scenes.generator.assembly import _assemble
from rtw_drive.scenes.generator.context import _Ctx
from rtw_drive.scenes.generator.crosswalk import _crosswalk_scene
from rtw_drive.scenes.generator.intersection import _intersection_scene
from rtw_drive.scenes.generator.merge import _merge_scene
from rtw_drive.scenes.generator.road import _road_scene
from rtw_drive.scenes.generator.static_obstacle import _static_scene
from rtw_drive.scenes.generator.suites import _SHARE_P, SCENE_TYPES, _check_suite, _rng
from rtw_drive.scenes.scene import (
    Scene,
)

_BUILDERS = {
    "intersection_straight": _intersection_scene,
    "intersection_left": _intersection_scene,
    "intersection_right": _intersection_scene,
    "crosswalk": _crosswalk_scene,
    "static_obstacle": _static_scene,
    "merge": _merge_scene,
}


def _builder(kind: str):
    return _road_scene if kind.startswith("road_") else _BUILDERS[kind]


def make_scene(suite: str, seed: int) -> Scene:
    """The scene of one (suite, seed) pair.

    :param suite: "train", "navtest" or "navhard" (navhard draws the harder distribution)
    :param seed: any non-negative integer below 2**63; the suite's own seeds are :func:`suite_seeds`
    """
    _check_suite(suite)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**63:
        raise ValueError(f"seed: expected a non-negative integer below 2**63, got {seed!r}")
    seed = int(seed)
    rng = _rng(suite, seed)
    hard = suite == "navhard"
    kind = SCENE_TYPES[rng.choice(len(SCENE_TYPES), p=_SHARE_P["hard" if hard else "standard"])]
    ctx = _Ctx(rng, hard)
    _builder(kind)(ctx, kind)
    return _assemble(ctx, suite, seed, kind)


def make_scenes(suite: str, seeds: Sequence[int]) -> list[Scene]:
    """Scenes for ``seeds`` of ``suite``: the same (suite, seed) always gives the same scene.

    :param suite: "train", "navtest" or "navhard"
    :param seeds: integer seeds, e.g. ``suite_seeds(suite)``
    :return: one :class:`~rtw_drive.scenes.scene.Scene` per seed, ids like ``"navtest/010123"``
    """
    _check_suite(suite)
    return [make_scene(suite, s) for s in np.asarray(seeds).reshape(-1).tolist()]
