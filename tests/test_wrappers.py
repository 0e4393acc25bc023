"""Tests of the stage reward wrappers (sb3_rtw.wrappers)."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from sb3_rtw.rewards import METRIC_KEYS, run_planning_reward, walk_planning_reward
from sb3_rtw.wrappers import StageRewardWrapper, VecStageRewardWrapper, find_vec_stage_wrapper

ENV_REWARD = 123.0


def metrics_of(action: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """A metrics-contract mapping for a 2-D 'endpoint' action (every contract key present)."""
    metrics = {key: 1.0 for key in METRIC_KEYS}
    metrics["dac"] = float(np.abs(action).max() < 0.9)
    metrics["nc"] = float(action[0] > -0.8)
    metrics["ep"] = float(np.clip((action[0] + 1.0) / 2.0, 0.0, 1.0))
    metrics["endpoint_l1"] = float(np.abs(action - target).sum() * 40.0)
    metrics["pdms"] = metrics["nc"] * metrics["dac"] * (5.0 * metrics["ep"] + 7.0) / 12.0
    return metrics


class OneStepMetricsEnv(gym.Env):
    """A one-step scoring env: the action is an endpoint, the info carries the metrics contract."""

    def __init__(self, steps: int = 1, metrics_every_step: bool = True) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.steps = steps
        self.metrics_every_step = metrics_every_step
        self.last_metrics: dict[str, float] | None = None

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.target = self.np_random.uniform(-0.5, 0.5, 2).astype(np.float32)
        self.t = 0
        return self.target.copy(), {}

    def step(self, action):
        self.t += 1
        done = self.t >= self.steps
        info = {}
        if done or self.metrics_every_step:
            self.last_metrics = metrics_of(np.clip(action, -1, 1), self.target)
            info["metrics"] = self.last_metrics
        return self.target.copy(), ENV_REWARD, done, False, info


def test_gym_wrapper_replaces_reward_and_passes_metrics():
    env = StageRewardWrapper(OneStepMetricsEnv(), {"run": "run", "walk": "walk"})
    assert env.stage == "run" and env.stage_names == ["run", "walk"]
    env.reset(seed=3)
    action = np.array([0.2, -0.1], np.float32)
    _, reward, terminated, _, info = env.step(action)
    inner = env.unwrapped.last_metrics
    assert info["metrics"] is inner and info["metrics"] == metrics_of(action, env.unwrapped.target)
    assert terminated and reward == pytest.approx(run_planning_reward(inner))
    assert info["env_reward"] == ENV_REWARD and info["stage"] == "run"
    env.set_stage("walk")
    env.reset(seed=3)
    _, reward, _, _, info = env.step(action)
    assert reward == pytest.approx(walk_planning_reward(info["metrics"])) and info["stage"] == "walk"
    assert reward != pytest.approx(run_planning_reward(info["metrics"]))


def test_gym_wrapper_callable_rewards_and_sequence():
    env = StageRewardWrapper(OneStepMetricsEnv(), {"mine": lambda m: 10.0 * m["ep"]}, stage="mine")
    env.reset(seed=0)
    _, reward, _, _, _ = env.step(np.array([0.0, 0.0], np.float32))
    assert reward == pytest.approx(5.0)
    env = StageRewardWrapper(OneStepMetricsEnv(), ["walk_released", "run"], stage="run")
    assert env.stage_names == ["walk_released", "run"] and env.stage == "run"
    env.add_reward("walk", "walk")
    env.set_stage("walk")
    assert env.stage == "walk"


def test_unknown_stage_and_bad_input():
    env = StageRewardWrapper(OneStepMetricsEnv(), {"run": "run", "walk": "walk"})
    with pytest.raises(ValueError, match=r"unknown stage 'sprint'.*run, walk"):
        env.set_stage("sprint")
    with pytest.raises(ValueError, match="unknown reward 'sprint'; known rewards"):
        StageRewardWrapper(OneStepMetricsEnv(), {"run": "sprint"})
    with pytest.raises(ValueError, match="rewards must"):
        StageRewardWrapper(OneStepMetricsEnv(), {})
    with pytest.raises(ValueError, match="rewards must"):
        StageRewardWrapper(OneStepMetricsEnv(), "run")
    with pytest.raises(ValueError, match="missing_metrics"):
        StageRewardWrapper(OneStepMetricsEnv(), ["run"], missing_metrics="skip")
    with pytest.raises(ValueError, match="already holds"):
        env.add_reward("run", "walk")
    with pytest.raises(ValueError, match="unknown stage"):
        VecStageRewardWrapper(DummyVecEnv([OneStepMetricsEnv]), ["run"], stage="walk")


def test_missing_metrics_modes_and_episode_summary():
    def run_episode(mode):
        env = StageRewardWrapper(Monitor(OneStepMetricsEnv(steps=3, metrics_every_step=False)), ["walk"], missing_metrics=mode)
        env.reset(seed=1)
        rewards, info = [], {}
        for _ in range(3):
            _, reward, terminated, _, info = env.step(np.zeros(2, np.float32))
            rewards.append(reward)
        assert terminated
        return rewards, info

    rewards, info = run_episode("zero")
    final = walk_planning_reward(info["metrics"])
    assert rewards == [0.0, 0.0, pytest.approx(final)]
    # the Monitor summary reports the stage reward's return; the env's is kept
    assert info["episode"]["r"] == pytest.approx(final) and info["episode"]["env_r"] == pytest.approx(3 * ENV_REWARD)
    rewards, _ = run_episode("env")
    assert rewards[:2] == [ENV_REWARD, ENV_REWARD]
    with pytest.raises(KeyError, match=r"docs/scoring\.md section 8"):
        run_episode("raise")


def test_missing_contract_key_raises():
    class Incomplete(OneStepMetricsEnv):
        def step(self, action):
            obs, reward, terminated, truncated, info = super().step(action)
            del info["metrics"]["endpoint_l1"]
            return obs, reward, terminated, truncated, info

    env = StageRewardWrapper(Incomplete(), ["walk"])
    env.reset(seed=0)
    with pytest.raises(KeyError, match=r"'endpoint_l1'.*docs/scoring\.md section 8"):
        env.step(np.zeros(2, np.float32))
    venv = VecStageRewardWrapper(DummyVecEnv([Incomplete, Incomplete]), ["walk"])
    venv.reset()
    with pytest.raises(KeyError, match=r"'endpoint_l1'.*docs/scoring\.md section 8"):
        venv.step(np.zeros((2, 2), np.float32))


@pytest.mark.parametrize("vectorized", [True, False])
def test_vec_wrapper_replaces_rewards_per_env(vectorized):
    n = 5
    base = DummyVecEnv([lambda: Monitor(OneStepMetricsEnv()) for _ in range(n)])
    walk = "walk" if vectorized else (lambda m: walk_planning_reward(dict(m)))
    venv = VecStageRewardWrapper(base, {"run": "run", "walk": walk})
    venv.seed(7)
    venv.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (n, 2)).astype(np.float32)
    for stage, fn in (("run", run_planning_reward), ("walk", walk_planning_reward)):
        venv.set_stage(stage)
        _, rewards, dones, infos = venv.step(actions)
        assert rewards.dtype == np.float32 and dones.all()
        expected = [fn(base.envs[i].unwrapped.last_metrics) for i in range(n)]
        np.testing.assert_allclose(rewards, expected, rtol=1e-6)
        for i, info in enumerate(infos):
            assert info["metrics"] == base.envs[i].unwrapped.last_metrics  # DummyVecEnv hands out copies
            assert info["stage"] == stage and info["env_reward"] == ENV_REWARD
            assert info["episode"]["r"] == pytest.approx(expected[i])
    assert venv.stage == "walk"
    assert find_vec_stage_wrapper(venv) is venv and find_vec_stage_wrapper(base) is None


def test_vec_wrapper_over_vecnormalize_and_partial_metrics():
    class Sometimes(OneStepMetricsEnv):
        def step(self, action):
            obs, reward, terminated, truncated, info = super().step(action)
            if action[1] > 0:
                del info["metrics"]
            return obs, reward, terminated, truncated, info

    base = VecNormalize(DummyVecEnv([Sometimes, Sometimes, Sometimes]), norm_reward=True)
    venv = VecStageRewardWrapper(base, ["run"])
    assert find_vec_stage_wrapper(VecNormalize(venv)) is venv
    venv.reset()
    actions = np.array([[0.1, -0.5], [0.2, 0.5], [0.3, -0.5]], np.float32)
    _, rewards, _, infos = venv.step(actions)
    assert rewards[1] == 0.0 and "metrics" not in infos[1]
    for i in (0, 2):
        assert rewards[i] == pytest.approx(run_planning_reward(infos[i]["metrics"]))


def _wrapped_env():
    return StageRewardWrapper(OneStepMetricsEnv(), {"run": "run", "walk": "walk"})


def test_subproc_set_stage_switches_every_sub_env():
    venv = SubprocVecEnv([_wrapped_env, _wrapped_env, _wrapped_env], start_method="fork")
    try:
        venv.seed(11)
        venv.reset()
        actions = np.array([[0.1, 0.2], [-0.3, 0.4], [0.5, -0.6]], np.float32)
        _, run_rewards, _, infos = venv.step(actions)
        np.testing.assert_allclose(run_rewards, [run_planning_reward(info["metrics"]) for info in infos], rtol=1e-6)
        venv.env_method("set_stage", "walk")
        assert venv.get_attr("stage") == ["walk"] * 3
        venv.seed(11)
        venv.reset()
        _, walk_rewards, _, infos = venv.step(actions)
        assert [info["stage"] for info in infos] == ["walk"] * 3
        np.testing.assert_allclose(walk_rewards, [walk_planning_reward(info["metrics"]) for info in infos], rtol=1e-6)
        assert not np.allclose(walk_rewards, run_rewards)
        assert venv.env_is_wrapped(StageRewardWrapper) == [True] * 3
    finally:
        venv.close()


def test_wrappers_copy_and_pickle():
    env = _wrapped_env()
    env.set_stage("walk")
    assert copy.deepcopy(env).stage == "walk"
