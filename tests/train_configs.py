"""Tiny ``sb3-rtw train`` configs shared by the CLI tests (not a test module)."""

from __future__ import annotations

import yaml

#: 20 train scenes, 16 queries x 4 plans per update: an epoch is 1.25 updates, each stage a few seconds
TINY = {
    "planner": "gaussian",
    "seed": 0,
    "env": {"n_envs": 8, "scenes": 20},
    "recipe": {"run_epochs": 1, "walk_epochs": 1},
    "grpo": {"group_size": 4, "batch_size": 16, "learning_rate": 1.0e-4},
    "policy_kwargs": {"net_arch": [16], "action_scale": "box", "log_std_init": -2.0},
}


def write_config(path, config) -> str:
    """Write ``config`` as YAML to ``path`` and return the path as a string."""
    with open(path, "w") as f:
        yaml.safe_dump(config, f)
    return str(path)
