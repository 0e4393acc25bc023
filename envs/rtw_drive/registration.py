"""Gymnasium registration of the bundled environments (done on ``import rtw_drive``)."""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {
    "rtw_drive/Train-v0": {"suite": "train"},
    "rtw_drive/Navtest-v0": {"suite": "navtest"},
    "rtw_drive/Navhard-v0": {"suite": "navhard"},
}


def register_envs() -> None:
    """Register ``rtw_drive/Train-v0``, ``Navtest-v0``, ``Navhard-v0`` and ``CommonRoad-v0`` (idempotent)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="rtw_drive.env:DrivingEnv", kwargs=kwargs)
    if "rtw_drive/CommonRoad-v0" not in gym.registry:
        # kwargs: paths (file or folder of CommonRoad XML files), plus DrivingEnv's own options
        gym.register(id="rtw_drive/CommonRoad-v0", entry_point="rtw_drive.scenes.commonroad:make_commonroad_env")
