"""``sb3-rtw train``: a recipe's stages with GRPO on rtw_drive, configured by a YAML file (``configs/``)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rtw_drive
import torch as th

from sb3_rtw import recipes
from sb3_rtw.experiments.common import PLANNERS, default_policy_kwargs, train_subset_env
from sb3_rtw.experiments.evaluation import suite_table
from sb3_rtw.experiments.plotting import markdown_table
from sb3_rtw.grpo import GRPO
from sb3_rtw.schedule import StageScheduleCallback
from sb3_rtw.sft import behaviour_cloning, collect_demonstrations

#: the keys ``sb3-rtw train`` reads from a config file (other keys are an error)
CONFIG_KEYS = ("planner", "seed", "out", "env", "sft", "init", "recipe", "grpo", "policy_kwargs", "eval")


def recipe_timesteps(stages: Sequence[Any], timesteps_per_epoch: int) -> int:
    """Total timesteps of a recipe: epochs x timesteps per epoch, or the stage's own timesteps."""
    total = 0
    for stage in stages:
        if getattr(stage, "timesteps", None):
            total += int(stage.timesteps)
        elif getattr(stage, "epochs", None):
            total += int(np.ceil(float(stage.epochs) * timesteps_per_epoch))
        else:
            raise ValueError(f"stage {getattr(stage, 'name', stage)!r} has neither epochs nor timesteps")
    return total


def train_recipe(
    config: Mapping[str, Any], recipe: str | None = None, progress_bar: bool = True, verbose: int = 1
) -> dict[str, Any]:
    """``sb3-rtw train``: optional SFT, then a recipe's stages with GRPO on rtw_drive, then a navtest table.

    :param config: the parsed YAML config (see ``configs/*.yaml``): ``planner``, ``seed``, ``out``,
        ``env`` (``n_envs``, ``scenes``: train seeds per epoch), ``sft`` (``scenes``, ``epochs``,
        ``batch_size``, ``learning_rate``; omit to skip SFT), ``init`` (a model zip to start from instead),
        ``recipe`` (``name`` and the recipe function's keyword arguments), ``grpo`` (GRPO keyword
        arguments), ``policy_kwargs``, ``eval`` (``suite``, ``n_scenes``; omit to skip)
    :param recipe: recipe name, overriding ``config["recipe"]["name"]``
    :return: ``paths`` (checkpoints, table), ``transitions`` and ``table`` (when evaluated)
    """
    unknown = sorted(set(config) - set(CONFIG_KEYS))
    if unknown:
        raise ValueError(f"config: unknown keys {unknown}; allowed: {list(CONFIG_KEYS)}")
    planner = config.get("planner", "gaussian")
    if planner not in PLANNERS:
        raise ValueError(f"planner must be one of {sorted(PLANNERS)}, got {planner!r}")
    seed = int(config.get("seed", 0))
    recipe_kwargs = dict(config.get("recipe") or {})
    name = recipe or recipe_kwargs.pop("name", None)
    recipe_kwargs.pop("name", None)
    if name is None:
        raise ValueError("recipe: give --recipe NAME or recipe.name in the config")
    stages = recipes.get_recipe(name, **recipe_kwargs)  # ValueError for an unknown name, listing the known ones
    out = str(config.get("out", os.path.join("runs", name)))
    os.makedirs(out, exist_ok=True)
    th.manual_seed(seed)

    env_cfg = dict(config.get("env") or {})
    train_seeds = np.asarray(rtw_drive.suite_seeds("train"))
    rl_seeds = train_seeds[: int(env_cfg.get("scenes", len(train_seeds)))]
    venv = train_subset_env(int(env_cfg.get("n_envs", 64)), rl_seeds)
    grpo_kwargs = dict(config.get("grpo") or {})
    paths: dict[str, str] = {}
    if config.get("init"):
        model = GRPO.load(config["init"], env=venv, seed=seed, tensorboard_log=os.path.join(out, "tb"), **grpo_kwargs)
        model.reanchor_reference()
    else:
        policy_kwargs = {**default_policy_kwargs(planner), **dict(config.get("policy_kwargs") or {})}
        model = GRPO(
            PLANNERS[planner],
            venv,
            policy_kwargs=policy_kwargs,
            tensorboard_log=os.path.join(out, "tb"),
            seed=seed,
            **grpo_kwargs,
        )
        if config.get("sft"):
            sft = dict(config["sft"])
            demo_seeds = train_seeds[: int(sft.pop("scenes", len(train_seeds)))]
            obs, actions = collect_demonstrations(rtw_drive.DrivingEnv(suite="train"), demo_seeds, progress_bar=progress_bar)
            behaviour_cloning(model, obs, actions, progress_bar=progress_bar, seed=seed, **sft)
            paths["sft"] = os.path.join(out, "sft.zip")
            model.save(paths["sft"])
    timesteps_per_epoch = len(rl_seeds) * model.group_size
    total = recipe_timesteps(stages, timesteps_per_epoch)
    schedule = StageScheduleCallback(stages, save_dir=out)
    model.learn(total, callback=schedule, progress_bar=progress_bar, tb_log_name=name)
    paths["final"] = os.path.join(out, "final.zip")
    model.save(paths["final"])
    for stage in stages:
        path = os.path.join(out, f"{stage.name}_end.zip")
        if os.path.exists(path):
            paths[f"{stage.name}_end"] = path
    result: dict[str, Any] = {"paths": paths, "transitions": [(n, int(t)) for n, t in schedule.transitions]}
    eval_cfg = config.get("eval")
    if eval_cfg:
        rows = suite_table({name: model}, suite=eval_cfg.get("suite", "navtest"), n_scenes=eval_cfg.get("n_scenes"))
        paths["table"] = os.path.join(out, "table.md")
        with open(paths["table"], "w") as f:
            f.write(markdown_table(rows))
        result["table"] = rows
        if verbose:
            print(markdown_table(rows))
    venv.close()
    if verbose:
        for key, path in paths.items():
            print(f"  {key:10s} {path}")
    return result
