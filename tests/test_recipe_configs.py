"""configs/<recipe>.yaml: one per recipe, as ``sb3-rtw train`` runs them, plus the ReCogDrive setting."""

from __future__ import annotations

import copy
import os

import pytest
import rtw_drive
import torch as th

from sb3_rtw.experiments.common import PLANNERS
from sb3_rtw.experiments.config import load_train_config
from sb3_rtw.experiments.training import train_recipe
from sb3_rtw.grpo import GRPO
from sb3_rtw.recipes import RECIPES, get_recipe
from sb3_rtw.stages import schedule_timesteps

CONFIGS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs")


def _load(name: str) -> dict:
    return load_train_config(os.path.join(CONFIGS, f"{name}.yaml"))


@pytest.mark.parametrize("name", sorted(RECIPES))
def test_each_recipe_config_parses_and_builds_its_stages_at_the_same_budget(name):
    config = _load(name)
    assert config["recipe"]["name"] == name and config["planner"] == "gaussian" and config["threads"] == 1
    recipe = {k: v for k, v in config["recipe"].items() if k != "name"}
    stages = get_recipe(name, **recipe)
    grpo = config["grpo"]
    total = schedule_timesteps(stages, config["env"]["scenes"], grpo["group_size"], grpo["batch_size"])
    assert total == 5 * config["env"]["scenes"] * grpo["group_size"]  # 5 epochs, in whole updates
    # trained as the release trains
    assert (grpo["batch_size"], grpo["minibatch_size"], grpo["n_epochs"], grpo["beta"]) == (128, 256, 1, 1e-3)
    assert (grpo["clip_range"], grpo["clip_range_high"], grpo["learning_rate"]) == (0.2, 0.3, 1e-6)
    assert config["policy_kwargs"]["optimizer_class"] == "adamw"
    if name in ("run_then_walk", "walk_then_run"):  # the second phase starts from a fresh optimizer
        assert [s.resets_optimizer for s in stages][-1] and not stages[0].resets_optimizer


def test_recogdrive_config_is_the_papers_recogdrive_setting():
    config = _load("recogdrive")
    assert config["planner"] == "diffusion"
    run, walk = get_recipe("run_then_walk", **{k: v for k, v in config["recipe"].items() if k != "name"})
    assert (run.epochs, walk.epochs) == (5, 1)
    assert (run.learning_rate, walk.learning_rate) == (1e-4, 1e-6)
    assert run.lr_schedule == walk.lr_schedule == "cosine"
    assert walk.reanchor and walk.reset_optimizer


def test_config_builds_adamw_with_weight_decay():
    config = _load("walk_and_run")
    env = rtw_drive.DrivingVecEnv(4, scenes=rtw_drive.make_scenes("train", range(4)))
    grpo = {k: v for k, v in config["grpo"].items() if v is not None}
    model = GRPO(PLANNERS[config["planner"]], env, policy_kwargs=config["policy_kwargs"], **grpo)
    assert isinstance(model.policy.optimizer, th.optim.AdamW)
    assert model.policy.optimizer.param_groups[0]["weight_decay"] == 1e-2
    assert model.policy.noise_kind == "smooth"


def test_walk_then_run_config_trains_end_to_end_at_a_small_scale(tmp_path):
    """The config as ``sb3-rtw train`` runs it, with only its sizes shrunk (scenes, rollout, SFT, evaluation)."""
    config = copy.deepcopy(_load("walk_then_run"))
    config["out"] = str(tmp_path / "wtr")
    config["env"].update(n_envs=8, scenes=8)
    config["sft"].update(scenes=40, epochs=2, batch_size=16)
    config["grpo"].update(batch_size=2, minibatch_size=4, group_size=4)  # 4 rollouts per epoch, as 512 / 128
    config["eval"].update(n_scenes=8)
    result = train_recipe(config, progress_bar=False, verbose=0)
    names = [name for name, _ in result["transitions"]]
    assert names == ["walk_1", "walk_2", "walk_3", "run"]
    # 3, 3 and 2 rollouts of Walk, then 12 of Run: 20 rollouts of 8 plans
    assert [step for _, step in result["transitions"]] == [0, 24, 48, 64]
    final = GRPO.load(result["paths"]["final"])
    assert final.num_timesteps == 160 and isinstance(final.policy.optimizer, th.optim.AdamW)
    assert 0.0 <= result["table"]["walk_then_run"]["pdms"] <= 100.0


def test_walk_and_run_alternating_interleaves_run_and_walk_in_one_run():
    from sb3_rtw.recipes import walk_and_run_alternating

    stages = walk_and_run_alternating(epochs=2.5, period=1.0, delta=5.0, run_first=False)
    assert [(s.name, s.reward, s.epochs) for s in stages] == [
        ("walk_1", "walk", 1.0),
        ("run_1", "run", 1.0),
        ("walk_2", "walk", 0.5),
    ]
    assert stages[0].reward_kwargs == {"delta": 5.0, "eta": 0.2} and stages[0].is_walk and not stages[1].is_walk
    assert not any(s.reanchor or s.resets_optimizer for s in stages)  # one KL reference, one optimizer
    with pytest.raises(ValueError, match="period must be a positive number"):
        walk_and_run_alternating(period=0)
