"""Stage reward wrappers: replace an env's reward by the reward of the current training stage.

Both wrappers hold named stage rewards (``{"run": "run", "walk": "walk"}``, or callables of a metrics mapping)
and expose ``set_stage(name)``. At every step the env's own reward is replaced by the current stage's reward,
computed from ``info["metrics"]`` (the metrics contract, docs/scoring.md section 8). The metrics themselves are
passed through untouched; the wrappers add ``info["stage"]`` (the stage name) and ``info["env_reward"]``
(the reward the env returned). A stage with several rewards (:class:`~sb3_rtw.rewards.MultiReward`, e.g.
``Stage(reward={"speed": "key:speed", "safe": safe_fn}, reward_weights=...)``) gets their weighted sum, and each
reward's value is reported in ``info["reward_components"]`` (GRPO logs ``rollout/reward/<name>_mean``).

- :class:`StageRewardWrapper` wraps one gymnasium env (use it inside each sub-env of a ``DummyVecEnv`` or
  ``SubprocVecEnv``: ``venv.env_method("set_stage", name)`` switches all of them).
- :class:`VecStageRewardWrapper` wraps a whole SB3 ``VecEnv`` (any kind, ``rtw_drive``'s batched one
  included) and scores all sub-envs that report metrics with one vectorised call when the reward allows it.
  :class:`~sb3_rtw.schedule.StageScheduleCallback` adds this wrapper itself when the env has neither wrapper.

Steps without metrics. A one-step scoring env reports metrics at every step. In a multi-step episode an env
may report them only at some steps (typically the last one). What a step without ``info["metrics"]`` gets is
set by ``missing_metrics``: ``"zero"`` (default: reward 0, so the episode's return is the stage reward of the
steps that were scored), ``"env"`` (keep the env's own reward at those steps) or ``"raise"`` (a ``KeyError``).

When an episode ends and a ``Monitor`` below the wrapper put its summary in ``info["episode"]``, the
summary's return ``"r"`` is replaced by the episode's stage-reward return (the env's is kept as ``"env_r"``),
so that SB3's ``rollout/ep_rew_mean`` reports the reward being optimised.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from sb3_rtw.rewards import REWARD_COMPONENTS_KEY, MultiReward, RewardFn, make_reward

MISSING_METRICS_OPTIONS = ("zero", "env", "raise")


class _StageRewards:
    """Named stage rewards and the current stage (shared by both wrappers)."""

    def __init__(
        self,
        rewards: Mapping[str, str | RewardFn] | Sequence[str],
        stage: str | None,
        missing_metrics: str,
        metrics_key: str,
    ) -> None:
        if isinstance(rewards, str) or not isinstance(rewards, (Mapping, Sequence)):
            raise ValueError(
                "rewards must map stage names to rewards (a registered name or a callable of a metrics mapping), "
                f"e.g. {{'run': 'run', 'walk': 'walk'}}, or be a sequence of registered names; got {rewards!r}"
            )
        if not isinstance(rewards, Mapping):
            rewards = {name: name for name in rewards}
        if not rewards:
            raise ValueError("rewards must hold at least one stage reward, got an empty mapping")
        if missing_metrics not in MISSING_METRICS_OPTIONS:
            raise ValueError(f"missing_metrics must be one of {MISSING_METRICS_OPTIONS}, got {missing_metrics!r}")
        self.rewards: dict[str, RewardFn] = {}
        for name, reward in rewards.items():
            self.add_reward(name, reward)
        self.missing_metrics = missing_metrics
        self.metrics_key = metrics_key
        self.stage = next(iter(self.rewards))
        if stage is not None:
            self.set_stage(stage)

    def add_reward(self, name: str, reward: str | RewardFn, overwrite: bool = False) -> None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"stage names must be non-empty strings, got {name!r}")
        if name in self.rewards and not overwrite:
            raise ValueError(f"the wrapper already holds a reward for stage {name!r}; pass overwrite=True to replace it")
        self.rewards[name] = make_reward(reward)

    def set_stage(self, name: str) -> None:
        if name not in self.rewards:
            raise ValueError(f"unknown stage {name!r}; this wrapper knows the stages {', '.join(self.rewards)}")
        self.stage = name

    @property
    def reward_fn(self) -> RewardFn:
        return self.rewards[self.stage]

    def missing(self, env_reward: float) -> float:
        if self.missing_metrics == "zero":
            return 0.0
        if self.missing_metrics == "env":
            return float(env_reward)
        raise KeyError(
            f"a step's info has no {self.metrics_key!r} entry (the metrics contract, docs/scoring.md section 8) and "
            "missing_metrics='raise'; use missing_metrics='zero' or 'env' for envs that score only some steps"
        )

    def score_one(self, metrics: Mapping[str, Any]) -> float:
        value = np.asarray(self.reward_fn(metrics), dtype=np.float64)
        if value.size != 1:
            raise ValueError(f"the reward of stage {self.stage!r} must return one number per metrics mapping, got {value!r}")
        return float(value.reshape(()))

    def components_one(self, metrics: Mapping[str, Any]) -> dict[str, float] | None:
        """The components of a several-reward stage for one metrics mapping (None for a single reward)."""
        fn = self.reward_fn
        if not isinstance(fn, MultiReward):
            return None
        out = {}
        for name, value in fn.components(metrics).items():
            value = np.asarray(value, dtype=np.float64)
            if value.size != 1:
                raise ValueError(f"reward {name!r} of stage {self.stage!r} must return one number per metrics mapping")
            out[name] = float(value.reshape(()))
        return out


class _StageMethods:
    """The stage API both wrappers expose (``stage``, ``stage_names``, ``set_stage``, ``add_reward``)."""

    _stages: _StageRewards

    @property
    def stage(self) -> str:
        """The current stage's name."""
        return self._stages.stage

    @property
    def stage_names(self) -> list[str]:
        """The names of the stages this wrapper holds a reward for."""
        return list(self._stages.rewards)

    def set_stage(self, name: str) -> None:
        """Switch (every sub-env) to the reward of stage ``name``; a ``ValueError`` lists the known stages if unknown."""
        self._stages.set_stage(name)

    def add_reward(self, name: str, reward: str | RewardFn, overwrite: bool = False) -> None:
        """Add the reward of a further stage."""
        self._stages.add_reward(name, reward, overwrite=overwrite)


def _fix_episode_summary(info: dict[str, Any], stage_return: float) -> None:
    episode = info.get("episode")
    if isinstance(episode, dict) and "r" in episode:
        info["episode"] = {**episode, "r": stage_return, "env_r": episode["r"]}


class StageRewardWrapper(_StageMethods, gym.Wrapper):
    """Replace a gymnasium env's reward by the current stage's reward of ``info["metrics"]``.

    :param env: the env; its ``info`` carries the metrics contract under ``metrics_key``
    :param rewards: stage name -> reward (a registered name such as ``"run"`` / ``"walk"`` or a callable of a
        metrics mapping), or a sequence of registered names (each stage named after its reward)
    :param stage: the initial stage (default: the first one)
    :param missing_metrics: what a step without metrics gets: ``"zero"``, ``"env"`` or ``"raise"``
        (see the module docstring)
    :param metrics_key: the ``info`` key holding the metrics mapping
    """

    def __init__(
        self,
        env: gym.Env,
        rewards: Mapping[str, str | RewardFn] | Sequence[str],
        stage: str | None = None,
        missing_metrics: str = "zero",
        metrics_key: str = "metrics",
    ) -> None:
        super().__init__(env)
        self._stages = _StageRewards(rewards, stage, missing_metrics, metrics_key)
        self._episode_return = 0.0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._episode_return = 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        metrics = info.get(self._stages.metrics_key)
        components = None if metrics is None else self._stages.components_one(metrics)
        if components is not None:
            reward = float(self._stages.reward_fn.combine(components))  # type: ignore[attr-defined]
            info[REWARD_COMPONENTS_KEY] = components
        else:
            reward = self._stages.missing(env_reward) if metrics is None else self._stages.score_one(metrics)
        info["env_reward"] = float(env_reward)
        info["stage"] = self._stages.stage
        self._episode_return += reward
        if terminated or truncated:
            _fix_episode_summary(info, self._episode_return)
            self._episode_return = 0.0
        return obs, reward, terminated, truncated, info


class _StackedMetrics(Mapping):
    """The metrics of several sub-envs as one mapping of arrays, stacked lazily per key."""

    def __init__(self, metrics: list[Mapping[str, Any]]) -> None:
        self._metrics = metrics
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._cache:
            self._cache[key] = np.array([float(np.asarray(m[key])) for m in self._metrics], dtype=np.float64)
        return self._cache[key]

    def __iter__(self) -> Iterator[str]:
        keys = set(self._metrics[0])
        for m in self._metrics[1:]:
            keys &= set(m)
        return iter(sorted(keys))

    def __len__(self) -> int:
        return sum(1 for _ in self)


class VecStageRewardWrapper(_StageMethods, VecEnvWrapper):
    """Replace a VecEnv's rewards by the current stage's reward of each sub-env's ``info["metrics"]``.

    :param venv: the vectorised env (DummyVecEnv, SubprocVecEnv, VecNormalize, rtw_drive's batched VecEnv...)
    :param rewards: stage name -> reward, as for :class:`StageRewardWrapper`
    :param stage: the initial stage (default: the first one)
    :param missing_metrics: what a step without metrics gets: ``"zero"``, ``"env"`` or ``"raise"``
    :param metrics_key: the ``info`` key holding the metrics mapping
    """

    def __init__(
        self,
        venv: VecEnv,
        rewards: Mapping[str, str | RewardFn] | Sequence[str],
        stage: str | None = None,
        missing_metrics: str = "zero",
        metrics_key: str = "metrics",
    ) -> None:
        super().__init__(venv)
        self._stages = _StageRewards(rewards, stage, missing_metrics, metrics_key)
        self._episode_returns = np.zeros(self.num_envs, dtype=np.float64)

    def reset(self) -> Any:
        self._episode_returns[:] = 0.0
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, env_rewards, dones, infos = self.venv.step_wait()
        key = self._stages.metrics_key
        rewards = np.zeros(self.num_envs, dtype=np.float64)
        scored = [i for i, info in enumerate(infos) if info.get(key) is not None]
        for i, info in enumerate(infos):
            if info.get(key) is None:
                rewards[i] = self._stages.missing(env_rewards[i])
        if scored:
            rewards[scored] = self._score(infos, scored)
        for i, info in enumerate(infos):
            info["env_reward"] = float(env_rewards[i])
            info["stage"] = self._stages.stage
        self._episode_returns += rewards
        for i in np.flatnonzero(dones):
            _fix_episode_summary(infos[i], float(self._episode_returns[i]))
            self._episode_returns[i] = 0.0
        return obs, rewards.astype(np.float32), dones, infos

    def _score(self, infos: list[dict[str, Any]], scored: list[int]) -> np.ndarray:
        key = self._stages.metrics_key
        fn = self._stages.reward_fn
        if isinstance(fn, MultiReward):  # several rewards: report each in info, the reward is their weighted sum
            values = np.empty(len(scored), dtype=np.float64)
            for j, i in enumerate(scored):
                components = self._stages.components_one(infos[i][key])
                infos[i][REWARD_COMPONENTS_KEY] = components
                values[j] = float(fn.combine(components))  # type: ignore[arg-type]
            return values
        if getattr(fn, "vectorized", False) and len(scored) > 1:
            stacked = _StackedMetrics([infos[i][key] for i in scored])
            values = np.asarray(fn(stacked), dtype=np.float64)
            if values.shape == (len(scored),):
                return values
            if values.size == 1:  # a reward that reads no per-plan key
                return np.full(len(scored), float(values.reshape(())))
            raise ValueError(
                f"the vectorised reward of stage {self._stages.stage!r} returned shape {values.shape} "
                f"for {len(scored)} metrics mappings"
            )
        return np.array([self._stages.score_one(infos[i][key]) for i in scored], dtype=np.float64)


def find_vec_stage_wrapper(venv: VecEnv) -> VecStageRewardWrapper | None:
    """The :class:`VecStageRewardWrapper` in a VecEnv's wrapper chain, or None."""
    env: Any = venv
    while env is not None:
        if isinstance(env, VecStageRewardWrapper):
            return env
        env = getattr(env, "venv", None) if isinstance(env, VecEnvWrapper) else None
    return None


__all__ = ["MISSING_METRICS_OPTIONS", "StageRewardWrapper", "VecStageRewardWrapper", "find_vec_stage_wrapper"]
