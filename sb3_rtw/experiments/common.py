"""What every experiment shares: the ``--planner`` choices, the demo's network sizes, a train-subset env."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

#: ``--planner`` choices -> GRPO policy aliases
PLANNERS = {"gaussian": "RunWalkPolicy", "token": "TokenPolicy", "diffusion": "DiffusionPolicy"}


def default_policy_kwargs(planner: str) -> dict[str, Any]:
    """Network sizes of the demo's planners (the same MLP trunk for every head)."""
    if planner == "gaussian":
        # raw [-1, 1] maps onto the plan Box, so one initial std suits x, y and heading
        return dict(net_arch=[256, 256], action_scale="box", log_std_init=-2.0)
    return dict(net_arch=[256, 256])


def train_subset_env(n_envs: int, seeds: Sequence[int]) -> Any:
    """A DrivingVecEnv over the train scenes of ``seeds`` only (its ``query_seeds`` are those seeds).

    The scenes are the train split's own objects (shared with every other train env), so that the
    scorer's per-scene caches are shared too.
    """
    import rtw_drive

    env = rtw_drive.DrivingEnv(suite="train")
    scenes = [env.get_scene(int(s)) for s in seeds]
    return rtw_drive.DrivingVecEnv(num_envs=n_envs, scenes=scenes)
