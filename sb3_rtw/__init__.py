"""sb3-rtw: Run-then-Walk GRPO for Stable-Baselines3.

The algorithm knows nothing of driving: rewards read only the metrics contract (docs/scoring.md section 8).
The experiments that run it on rtw_drive (the ``sb3-rtw`` command) live in :mod:`sb3_rtw.experiments`.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _distribution_version
from typing import Any

try:  # the version is written once, in pyproject.toml; both packages read the installed distribution's metadata
    __version__ = _distribution_version("sb3-rtw")
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"

_LAZY = {
    "GRPO": "sb3_rtw.grpo",
    "RunWalkPolicy": "sb3_rtw.policies",
    "PlannerPolicy": "sb3_rtw.policies",
    "TokenTrajectoryPolicy": "sb3_rtw.policies",
    "DiffusionTrajectoryPolicy": "sb3_rtw.policies",
    "StageScheduleCallback": "sb3_rtw.schedule",
    "Stage": "sb3_rtw.stages",
    "Plateau": "sb3_rtw.stages",
    "StageRewardWrapper": "sb3_rtw.wrappers",
    "VecStageRewardWrapper": "sb3_rtw.wrappers",
    "behaviour_cloning": "sb3_rtw.sft",
    "rewards": None,
    "recipes": None,
}

__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = _LAZY[name]
        if module is None:
            return importlib.import_module(f"sb3_rtw.{name}")
        return getattr(importlib.import_module(module), name)
    raise AttributeError(f"module 'sb3_rtw' has no attribute {name!r}")
