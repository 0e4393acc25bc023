"""Training as the paper's release trains: minibatch steps per rollout (clipping binds), AdamW with weight decay,
a fresh optimizer at a stage switch, per-stage KL weight and cosine learning rate (sb3_rtw.recipes.release_grpo_kwargs)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch as th
from planner_checks import PlanBandit
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_rtw import GRPO, StageScheduleCallback, recipes
from sb3_rtw.policies import resolve_optimizer_class
from sb3_rtw.stages import Stage


def _env(n: int = 8) -> DummyVecEnv:
    return DummyVecEnv([PlanBandit for _ in range(n)])


def _logged(model: GRPO, tmp_path, timesteps: int, **learn_kwargs) -> list[dict[str, str]]:
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(timesteps, **learn_kwargs)
    with open(tmp_path / "progress.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("minibatch_size", [None, 8])
def test_clip_fraction_is_logged_and_binds_with_several_steps_per_rollout(tmp_path, minibatch_size):
    # 8 queries x 4 samples = 32 per rollout: one step on the whole batch, or 4 minibatch steps of 8
    model = GRPO(
        "RunWalkPolicy",
        _env(),
        group_size=4,
        batch_size=8,
        minibatch_size=minibatch_size,
        learning_rate=3e-3,
        beta=1e-3,
        policy_kwargs={"net_arch": [32], "action_scale": "box", "log_std_init": -2.0},
        seed=0,
    )
    rows = _logged(model, tmp_path, 3 * 32)
    fractions = [float(r["train/clip_fraction"]) for r in rows]
    assert len(fractions) == 3
    if minibatch_size is None:  # one step per rollout: the ratio is exactly 1 when the loss is computed
        assert fractions == [0.0, 0.0, 0.0]
    else:  # the later minibatches see a moved policy: ratios leave [0.8, 1.2]
        assert all(f > 0.0 for f in fractions)
    assert model._n_updates == 3 * (1 if minibatch_size is None else 4)


def test_optimizer_by_name_with_weight_decay_survives_save_load(tmp_path):
    assert resolve_optimizer_class("AdamW") is th.optim.AdamW
    assert resolve_optimizer_class("torch.optim.NAdam") is th.optim.NAdam
    with pytest.raises(ValueError, match="optimizer_class must be"):
        resolve_optimizer_class("lion")
    kwargs = {"optimizer_class": "adamw", "optimizer_kwargs": {"weight_decay": 1e-2}, "net_arch": [16]}
    model = GRPO("RunWalkPolicy", _env(2), group_size=2, batch_size=1, policy_kwargs=kwargs)
    assert isinstance(model.policy.optimizer, th.optim.AdamW)
    assert model.policy.optimizer.param_groups[0]["weight_decay"] == 1e-2
    model.learn(2)
    model.save(tmp_path / "m.zip")
    loaded = GRPO.load(tmp_path / "m.zip")
    assert isinstance(loaded.policy.optimizer, th.optim.AdamW)
    assert loaded.policy.optimizer.state_dict()["state"].keys() == model.policy.optimizer.state_dict()["state"].keys()


def test_reset_optimizer_gives_fresh_moments_and_records_the_class(tmp_path):
    model = GRPO("RunWalkPolicy", _env(2), group_size=2, batch_size=2, policy_kwargs={"net_arch": [16]}, seed=0)
    model.learn(8)
    assert model.policy.optimizer.state_dict()["state"]  # Adam moments after two updates
    model.reset_optimizer()
    assert isinstance(model.policy.optimizer, th.optim.Adam) and not model.policy.optimizer.state_dict()["state"]
    model.reset_optimizer("adamw", {"weight_decay": 0.05})
    assert isinstance(model.policy.optimizer, th.optim.AdamW)
    assert model.policy_kwargs["optimizer_class"] is th.optim.AdamW
    model.save(tmp_path / "m.zip")
    assert GRPO.load(tmp_path / "m.zip").policy.optimizer.param_groups[0]["weight_decay"] == 0.05


def test_stage_switch_resets_the_optimizer_and_sets_kl_weight_and_cosine_rate():
    class Probe(StageScheduleCallback):
        """Records, at every rollout start, the optimizer's step count, the KL weight and the learning rate."""

        seen: list[tuple[str, int, float, float]] = []

        def _on_rollout_start(self) -> None:
            super()._on_rollout_start()
            if self.finished:  # the rollout after the last stage is not trained on
                return
            state = self.model.policy.optimizer.state_dict()["state"]
            steps = int(next(iter(state.values()))["step"]) if state else 0
            lr = self.model.lr_schedule(self.model._current_progress_remaining)
            self.seen.append((self.current_stage.name, steps, self.model.beta, lr))

    env = _env(4)
    env.query_seeds = np.arange(8)  # 8 queries per epoch: 2 updates of 4 queries
    model = GRPO("RunWalkPolicy", env, group_size=2, batch_size=4, beta=0.04, policy_kwargs={"net_arch": [16]}, seed=0)
    stages = recipes.run_then_walk(
        run_epochs=1,
        walk_epochs=1,
        run_learning_rate=1e-4,
        walk_learning_rate=1e-6,
        run_beta=1e-3,
        walk_beta=0.0,
        lr_schedule="cosine",
    )
    assert stages[1].reset_optimizer and stages[1].resets_optimizer and not stages[0].resets_optimizer
    probe = Probe(stages, min_safe_support=0.0)
    model.learn(10**6, callback=probe)
    names = [name for name, *_ in probe.seen]
    assert names == ["run", "run", "walk", "walk"]
    # Run: steps 0, 1 (its Adam), then Walk starts from a fresh optimizer: 0, 1 again
    assert [steps for _, steps, _, _ in probe.seen] == [0, 1, 0, 1]
    assert [beta for _, _, beta, _ in probe.seen] == [1e-3, 1e-3, 0.0, 0.0]
    lrs = [lr for *_, lr in probe.seen]
    assert lrs[0] == pytest.approx(1e-4) and lrs[1] == pytest.approx(0.5e-4)  # cosine over the stage
    assert lrs[2] == pytest.approx(1e-6) and lrs[3] == pytest.approx(0.5e-6)
    # without the reset, Walk carries Run's optimizer on
    probe.seen.clear()
    model = GRPO("RunWalkPolicy", env, group_size=2, batch_size=4, policy_kwargs={"net_arch": [16]}, seed=0)
    model.learn(10**6, callback=Probe(recipes.run_then_walk(1, 1, reset_optimizer=False), min_safe_support=0.0))
    assert [steps for _, steps, _, _ in probe.seen] == [0, 1, 2, 3]


def test_stage_optimizer_options_validated():
    with pytest.raises(ValueError, match="reset_optimizer must be True or False"):
        Stage("run", "run", epochs=1, reset_optimizer="yes")
    with pytest.raises(ValueError, match="optimizer_class must be"):
        Stage("run", "run", epochs=1, optimizer_class="lion")
    with pytest.raises(ValueError, match="optimizer_kwargs must be a dict"):
        Stage("run", "run", epochs=1, optimizer_kwargs=[0.1])
    assert Stage("walk", "walk", epochs=1, optimizer_class="adamw").resets_optimizer


def test_release_grpo_kwargs_build_the_release_update():
    kwargs = recipes.release_grpo_kwargs(learning_rate=1e-5)
    assert (kwargs["batch_size"], kwargs["group_size"], kwargs["minibatch_size"], kwargs["n_epochs"]) == (128, 8, 256, 1)
    assert (kwargs["beta"], kwargs["clip_range"], kwargs["clip_range_high"]) == (1e-3, 0.2, 0.3)
    kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], "net_arch": [16]}
    model = GRPO("RunWalkPolicy", _env(8), **kwargs)
    assert isinstance(model.policy.optimizer, th.optim.AdamW)
    assert model.policy.optimizer.param_groups[0]["weight_decay"] == 1e-2
    assert model.batch_size * model.group_size // model.minibatch_size == 4  # optimizer steps per rollout
