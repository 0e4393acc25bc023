"""Regressions of what a new user hit (issue 12), at the library level: budgets in whole updates, resuming from a
CheckpointCallback zip, the learning-rate schedule and the progress bar at the end of learn(), TRL / PPO names,
and rtw_drive.evaluate on a bare policy.

The CLI's side (config schema, Ctrl-C, --resume) is in tests/test_cli_resume.py, rl-zoo3 in tests/test_zoo_optimize.py,
the docs' snippets in tests/test_docs_snippets.py and `tensorboard --logdir` in tests/test_tensorboard_cli.py.
"""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_rtw.grpo import GRPO
from sb3_rtw.rewards import METRIC_KEYS
from sb3_rtw.schedule import StageScheduleCallback
from sb3_rtw.stages import Stage, schedule_timesteps

N_SEEDS, GROUP, BATCH, N_ENVS = 20, 4, 8, 4  # 2.5 updates per epoch: stage lengths are not whole updates


class EndpointEnv(gym.Env):
    """One-step scoring env over 20 query seeds, with the metrics contract in its info."""

    query_seeds = list(range(100, 100 + N_SEEDS))

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.target = self.np_random.uniform(-0.5, 0.5, 2).astype(np.float32)
        return self.target.copy(), {}

    def step(self, action):
        metrics = dict.fromkeys(METRIC_KEYS, 1.0)
        metrics["endpoint_l1"] = float(np.abs(np.clip(action, -1, 1) - self.target).sum() * 40.0)
        metrics["ep"] = float(np.clip((action[0] + 1.0) / 2.0, 0.0, 1.0))
        metrics["pdms"] = (5.0 * metrics["ep"] + 7.0) / 12.0
        return self.target.copy(), metrics["pdms"], True, False, {"metrics": metrics}


def _model(**kwargs) -> GRPO:
    env = DummyVecEnv([EndpointEnv for _ in range(N_ENVS)])
    kwargs = {"group_size": GROUP, "batch_size": BATCH, "policy_kwargs": {"net_arch": [16]}, "seed": 0, **kwargs}
    return GRPO("RunWalkPolicy", env, **kwargs)


def _stages() -> list[Stage]:
    return [Stage("run", "run", epochs=1.5), Stage("walk", "walk", epochs=2)]


class Collect(KVWriter):
    def __init__(self) -> None:
        self.rows: list[dict] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.rows.append(dict(key_values))


# ------------------------------------------------------------------------------- item 1: whole-update budgets
def test_schedule_budget_runs_every_stage_to_its_end_and_writes_the_last_checkpoint(tmp_path):
    stages = _stages()
    total = schedule_timesteps(stages, N_SEEDS, GROUP, BATCH)
    rollout = GROUP * BATCH
    # 1.5 epochs = 3.75 updates -> 4; 2 epochs = 5 updates: 9 updates, more than epochs x scenes x group_size (7 updates)
    assert total == 9 * rollout > int(3.5 * N_SEEDS * GROUP)
    model = _model()
    callback = StageScheduleCallback(stages, save_dir=tmp_path)
    model.learn(total, callback=callback)
    assert callback.finished and model._n_updates == 9
    assert callback.transitions == [("run", 0), ("walk", 4 * rollout)]
    assert (tmp_path / "walk_end.zip").is_file()


def test_a_budget_too_short_for_the_schedule_is_said_before_and_after(tmp_path):
    model = _model()
    with pytest.warns(UserWarning) as record:
        model.learn(int(3.5 * N_SEEDS * GROUP), callback=StageScheduleCallback(_stages(), save_dir=tmp_path))
    messages = [str(w.message) for w in record]
    assert any("needs" in m and "walk_end.zip will not be written" in m for m in messages)
    assert any("ran out in stage 'walk'" in m for m in messages)
    assert not (tmp_path / "walk_end.zip").exists()


# ----------------------------------------------------------------- item 2: resuming from a mid-Walk checkpoint
def test_resuming_from_a_checkpoint_callback_zip_mid_walk_gives_the_uninterrupted_lengths(tmp_path):
    stages = _stages()
    total = schedule_timesteps(stages, N_SEEDS, GROUP, BATCH)
    reference = _model()
    schedule = StageScheduleCallback(stages)
    # saves at every 3rd vec-env step, i.e. in the middle of rollouts (a rollout is 8 steps of the 4 slots)
    checkpoints = CheckpointCallback(save_freq=3, save_path=str(tmp_path), name_prefix="ckpt")
    reference.learn(total, callback=[schedule, checkpoints])
    walk_start = dict(schedule.transitions)["walk"]
    mid_walk = sorted(
        (p for p in tmp_path.glob("ckpt_*_steps.zip") if walk_start + 16 < int(p.stem.split("_")[1]) < total - 16),
        key=lambda p: int(p.stem.split("_")[1]),
    )
    assert mid_walk
    for path in (mid_walk[0], mid_walk[len(mid_walk) // 2]):
        resumed = GRPO.load(path, env=DummyVecEnv([EndpointEnv for _ in range(N_ENVS)]))
        again = StageScheduleCallback(stages)
        resumed.learn(total - resumed.num_timesteps, callback=again, reset_num_timesteps=False)
        assert again.finished and again.transitions == schedule.transitions
        assert resumed.num_timesteps == reference.num_timesteps == total
        assert resumed._n_updates == reference._n_updates
        assert resumed.current_epoch == reference.current_epoch


def _epoch_key_in_subprocess(hash_seed: str) -> str:
    code = "import numpy as np\nfrom sb3_rtw.grpo import query_seeds_key\nprint(query_seeds_key(np.arange(100, 120)))"
    env = {**os.environ, "PYTHONHASHSEED": hash_seed}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout


def test_the_epoch_order_key_is_the_same_in_every_process():
    assert _epoch_key_in_subprocess("1") == _epoch_key_in_subprocess("2")


# ------------------------------------------------------------ item 5: the end of learn(): lr and progress bar
def test_linear_learning_rate_never_negative_and_last_update_sized_to_the_budget():
    env = make_vec_env("CartPole-v1", n_envs=4, seed=0)
    model = GRPO("MlpPolicy", env, group_size=4, batch_size=1, learning_rate=lambda p: p * 1e-3, seed=0)
    out = Collect()
    model.set_logger(Logger(folder=None, output_formats=[out]))
    model.learn(300)  # 4 CartPole episodes per update: the last group overshoots 300 steps
    rates = [row["train/learning_rate"] for row in out.rows if "train/learning_rate" in row]
    assert model.num_timesteps > 300 and min(rates) >= 0.0
    # one-step episodes: the last update draws only the queries the budget needs
    model = _model()
    model.learn(100)  # 3 updates of 32 steps, then 1 query of 4
    assert model.num_timesteps == 100 and model.last_group_rewards.shape == (1, GROUP)


def test_progress_bar_counts_the_transitions_trained_on(monkeypatch):
    import stable_baselines3.common.callbacks as sb3_callbacks

    bars = []

    class Bar:
        def __init__(self, total: int) -> None:
            self.total, self.n = total, 0
            bars.append(self)

        def update(self, n: int) -> None:
            self.n += n

        def refresh(self) -> None:
            pass

        def close(self) -> None:
            pass

    seen = []

    class Watch(BaseCallback):
        def _on_rollout_end(self) -> None:
            seen.append((self.model.num_timesteps, bars[0].n))

        def _on_step(self) -> bool:
            return True

    monkeypatch.setattr(sb3_callbacks, "tqdm", Bar)
    env = make_vec_env("CartPole-v1", n_envs=4, seed=0)  # 3 episodes per update on 4 slots: one slot always idles
    model = GRPO("MlpPolicy", env, group_size=3, batch_size=1, seed=0)
    model.learn(400, callback=Watch(), progress_bar=True)
    assert seen and all(bar <= steps for steps, bar in seen)
    assert bars[0].n == min(model.num_timesteps, 400) and bars[0].total == 400


# ---------------------------------------------------------------------------------- item 12: TRL / PPO names
@pytest.mark.parametrize(
    "name,value,hint",
    [
        ("num_generations", 8, "group_size"),
        ("epsilon", 0.2, "clip_range"),
        ("epsilon_high", 0.28, "clip_range_high"),
        ("num_iterations", 2, "n_epochs"),
        ("per_device_train_batch_size", 8, "minibatch_size"),
        ("n_steps", 2048, "rollout is GRPO.s batch_size"),
        ("gae_lambda", 0.95, "no critic"),
    ],
)
def test_trl_and_ppo_names_say_what_grpo_calls_them(name, value, hint):
    with pytest.raises(TypeError, match=hint):
        _model(**{name: value})


def test_trl_scale_rewards_booleans_and_dapo_loss():
    assert _model(scale_rewards=True).scale_rewards == "group"
    assert _model(scale_rewards=False).scale_rewards == "none"
    assert _model(loss_type="dapo").loss_type == "dapo"  # TRL's default loss, accepted since issue 21


# ------------------------------------------------------------------------- item 8: evaluate a bare policy
def test_evaluate_accepts_a_bare_policy(tmp_path):
    import rtw_drive

    from sb3_rtw.policies import RunWalkPolicy

    env = rtw_drive.DrivingVecEnv(4, scenes=rtw_drive.make_scenes("train", range(8)))
    model = GRPO("RunWalkPolicy", env, policy_kwargs=dict(net_arch=[16], action_scale="box"), seed=0)
    model.policy.save(str(tmp_path / "policy.pt"))
    policy = RunWalkPolicy.load(str(tmp_path / "policy.pt"))
    scenes = rtw_drive.make_scenes("navtest", rtw_drive.suite_seeds("navtest")[:8])
    from_policy = rtw_drive.evaluate(policy, scenes=scenes, name="policy", baselines=False)
    from_model = rtw_drive.evaluate(model, scenes=scenes, name="policy", baselines=False)
    np.testing.assert_array_equal(from_policy.per_scene["policy"]["pdms"], from_model.per_scene["policy"]["pdms"])
