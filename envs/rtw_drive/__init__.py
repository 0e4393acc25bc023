"""rtw_drive: driving scenes, NAVSIM-style scoring, and gymnasium / SB3 environments.

``rtw_drive`` knows nothing of ``sb3_rtw``: the two meet only in the metrics contract
(``METRIC_KEYS``, docs/scoring.md section 8).
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _distribution_version
from typing import Any

from rtw_drive.registration import register_envs
from rtw_drive.scenes.scene import Agent, DrivableArea, EgoState, Lane, Scene, SceneValidationError, TrafficLight

try:  # the version is written once, in pyproject.toml; both packages read the installed distribution's metadata
    __version__ = _distribution_version("sb3-rtw")
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"

#: The metrics contract (docs/scoring.md section 8): every scored plan yields at least these keys.
METRIC_KEYS: tuple[str, ...] = (
    "nc", "dac", "ddc", "tlc", "ep", "ttc", "comfort", "lk", "hc", "ec", "pdms", "epdms",
    "endpoint_l1", "l2_1s", "l2_2s", "l2_3s", "collision_1s", "collision_2s", "collision_3s",
)  # fmt: skip

# Public names resolved lazily so that importing rtw_drive stays cheap.
_LAZY = {
    "make_scenes": "rtw_drive.scenes.generator",
    "SUITES": "rtw_drive.scenes.generator",
    "suite_seeds": "rtw_drive.scenes.generator",
    "score": "rtw_drive.scoring",
    "Scorer": "rtw_drive.scoring",
    "reference_score": "rtw_drive.scoring.reference",
    "evaluate": "rtw_drive.evaluation",
    "DrivingEnv": "rtw_drive.env",
    "DrivingVecEnv": "rtw_drive.vec_env",
    "render_bev": "rtw_drive.render",
    "load_commonroad": "rtw_drive.scenes.commonroad",
    "load_metric_caches": "rtw_drive.scenes.navsim",
    "navsim_pdm_score": "rtw_drive.scenes.navsim",
}

#: the public submodules, each an attribute of ``rtw_drive`` (imported on first use): ``rtw_drive.evaluation.X`` works
#: in a fresh interpreter without ``import rtw_drive.evaluation``
SUBMODULES = (
    "distributed", "env", "evaluation", "observation", "registration", "render", "scenes", "scoring", "testing",
    "vec_env",
)  # fmt: skip

__all__ = [
    "METRIC_KEYS",
    "Agent",
    "DrivableArea",
    "EgoState",
    "Lane",
    "Scene",
    "SceneValidationError",
    "TrafficLight",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in SUBMODULES:  # importing a submodule also sets it as this attribute
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'rtw_drive' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY, *SUBMODULES})


register_envs()
