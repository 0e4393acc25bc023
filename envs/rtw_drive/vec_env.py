"""``DrivingVecEnv``: an SB3 ``VecEnv`` of one-step driving queries, scored in one batched call per step.

It behaves like ``DummyVecEnv([lambda: DrivingEnv(...)] * n)`` (same observations, rewards, infos and
seeding protocol) but scores the plans of all sub-envs in a single vectorised
:func:`rtw_drive.scoring.score_flat` call, and all sub-envs share one :class:`~rtw_drive.env.SceneStore`:
sub-envs reset with the same seed share one :class:`Scene` object (generated once), one observation and
the scorer's per-scene caches (reference proposals for EP, polygons). This is what GRPO groups need:
``group_size`` sub-envs reset with one query seed.

Seeding follows SB3's protocol exactly as ``DummyVecEnv`` does: ``venv.seed(s)`` (or setting
``venv._seeds`` directly) and ``venv.set_options(...)`` are consumed by the next ``reset()``; sub-env ``i``
then resets with ``seed=_seeds[i]``. Every episode ends after one step; the vec env auto-resets the
sub-env (drawing the next scene from that sub-env's ``np_random``) and puts the finished episode's
observation in ``infos[i]["terminal_observation"]``.

GRPO collects a rollout in waves of ``num_envs`` episodes and each wave's step is one scorer call, so
``num_envs = group_size * batch_size`` scores a whole rollout in one call (the scorer's fixed per-call cost, mostly
the tracker's 40 steps, is then paid once per rollout; see docs/environments.md).

``get_attr`` / ``set_attr`` / ``env_method`` act on the per-sub-env :class:`~rtw_drive.env.DrivingEnv`
objects held in :attr:`envs` (with ``wrapper_class``, on the wrapped sub-envs, as ``DummyVecEnv`` does):
e.g. ``get_attr("query_seeds")``, ``env_method("set_reward", "epdms", indices=[0])``, or
``env_method("set_stage", "walk")`` on sub-envs wrapped in ``sb3_rtw.StageRewardWrapper``; a sub-env's
``reward`` is read at every step. Without wrappers the sub-envs are never stepped one by one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from rtw_drive.env import (
    DrivingEnv,
    RewardSpec,
    SceneStore,
    check_plans,
    compute_reward,
    deepcopy_sharing,
    get_store,
    metrics_rows,
    score_plans,
)
from rtw_drive.scenes.scene import Scene


class DrivingVecEnv(VecEnv):
    """``num_envs`` one-step driving envs, scored together.

    :param num_envs: number of sub-environments
    :param suite: "train", "navtest" or "navhard" (ignored when ``scenes`` is given)
    :param obs: "vector", "bev" or "dict" (see :class:`~rtw_drive.env.DrivingEnv`)
    :param scenes: a custom list of scenes instead of a suite
    :param reward: metric name or callable on the batched metrics (see :class:`~rtw_drive.env.DrivingEnv`)
    :param on_invalid: "raise" or "zero" for NaN / inf plans
    :param render_mode: None or "rgb_array"
    :param wrapper_class: optional gymnasium wrapper (e.g. ``sb3_rtw.StageRewardWrapper``) applied to each
        sub-env, as ``make_vec_env`` does; plans are still scored in one batch, then each wrapped sub-env
        steps on its pre-computed result, so that wrappers see an ordinary ``DrivingEnv.step``
    :param wrapper_kwargs: keyword arguments of ``wrapper_class``
    :param scorer: None (the local scorer), or an object whose ``score_flat(scenes, plans, scene_index)`` scores each
        step's plans instead, e.g. :class:`rtw_drive.distributed.RayScorer` (scenes on Ray actors) or
        :class:`rtw_drive.Scorer`; it must return what :func:`rtw_drive.scoring.score_flat` does. Copies of the env
        share it.
    """

    def __init__(
        self,
        num_envs: int,
        suite: str = "train",
        obs: str = "vector",
        scenes: Sequence[Scene] | SceneStore | None = None,
        reward: RewardSpec = "pdms",
        on_invalid: str = "raise",
        render_mode: str | None = None,
        wrapper_class: Callable[..., gym.Env] | None = None,
        wrapper_kwargs: dict[str, Any] | None = None,
        scorer: Any | None = None,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if scorer is not None and not callable(getattr(scorer, "score_flat", None)):
            raise ValueError(f"scorer must be None or have a score_flat(scenes, plans, scene_index) method, got {scorer!r}")
        self.scorer = scorer
        self.store = get_store(suite, scenes)
        self._base = [
            DrivingEnv(suite=suite, obs=obs, scenes=self.store, reward=reward, on_invalid=on_invalid, render_mode=render_mode)
            for _ in range(int(num_envs))
        ]
        self.wrapped = wrapper_class is not None
        self.envs: list[gym.Env] = (
            [wrapper_class(e, **(wrapper_kwargs or {})) for e in self._base] if wrapper_class is not None else list(self._base)
        )
        env = self.envs[0]
        super().__init__(int(num_envs), env.observation_space, env.action_space)
        self.render_mode = render_mode
        self.metadata = env.metadata
        self.obs_kind = obs
        self.on_invalid = on_invalid
        #: without wrappers, the sub-envs' current observations, one row each; private (reset / step return copies), so
        #: that the rows of an old batch can be handed out as the terminal observations of the episodes started from them
        self._obs_batch: Any = None
        self._actions: np.ndarray | None = None

    @property
    def query_seeds(self) -> np.ndarray:
        return self.store.seeds

    def prefetch(self, seeds: Sequence[int] | None = None) -> None:
        """Generate the scenes of ``seeds`` (default: all query seeds) and their observations now.

        Scenes are otherwise generated on first use, and every auto-reset draws a random query seed, so a
        first epoch over a split also pays for generating scenes it never scores; call this once up front
        to move that cost out of the training loop.
        """
        self.store.prefetch_all(seeds, self.obs_kind)

    # ------------------------------------------------------------------ observations
    def _stack(self, items: list[Any]) -> VecEnvObs:
        if self.obs_kind == "dict":
            return {k: np.stack([it[k] for it in items]) for k in ("vector", "bev")}
        return np.stack(items)

    def _returned(self) -> VecEnvObs:
        """A copy of the current observations (what reset / step return: the caller may write into it)."""
        obs = self._obs_batch
        if isinstance(obs, dict):
            return {k: v.copy() for k, v in obs.items()}
        return obs.copy()

    def _obs_rows(self, obs: VecEnvObs) -> list[Any]:
        """The rows of a batch of observations (views; a dict per row for dict observations)."""
        if isinstance(obs, dict):
            return [dict(zip(obs, row, strict=True)) for row in zip(*obs.values(), strict=True)]
        return list(obs)

    def _start_episodes(self, seeds: Sequence[int | None], options: Sequence[dict[str, Any] | None]) -> None:
        """Reset every (unwrapped) sub-env, as ``DrivingEnv.reset`` does, with the observations and infos of all of
        them built at once: the same values, from one lookup per distinct scene."""
        scene_seeds = []
        for env, seed, option in zip(self._base, seeds, options, strict=True):
            env._start_episode(seed, option or None)
            scene_seeds.append(env.scene_seed)
        self._obs_batch, human = self.store.rows(scene_seeds, self.obs_kind)
        self.reset_infos[:] = [env._info(plan) for env, plan in zip(self._base, human, strict=True)]

    def _reset_env(self, i: int, seed: int | None, options: dict[str, Any] | None) -> Any:
        obs, self.reset_infos[i] = self.envs[i].reset(seed=seed, options=options or None)
        return obs

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> VecEnvObs:
        seeds = [s for s in dict.fromkeys(self._seeds) if s is not None and s in self.store]
        if seeds:
            self.store.prefetch(seeds)  # one make_scenes call for all new scenes
        if self.wrapped:  # the wrapped sub-envs' own observations, stacked (no batch is kept)
            obs = self._stack([self._reset_env(i, self._seeds[i], self._options[i]) for i in range(self.num_envs)])
        else:
            self._start_episodes(self._seeds, self._options)
            obs = self._returned()
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("call step_async() before step_wait()")
        base = self._base
        if any(env.scene is None for env in base):
            raise RuntimeError("call reset() before step()")
        plans, bad = check_plans(self._actions, self.num_envs, self.on_invalid, name="actions")
        self._actions = None

        # one scorer call: unique scene objects, each scored once per plan that uses it
        scenes: list[Scene] = []
        slot: dict[int, int] = {}
        index = np.empty(self.num_envs, dtype=np.int64)
        for i, env in enumerate(base):
            key = id(env.scene)
            if key not in slot:
                slot[key] = len(scenes)
                scenes.append(env.scene)  # type: ignore[arg-type]
            index[i] = slot[key]
        metrics = score_plans(scenes, plans, index, bad, scorer=self.scorer)

        rewards = np.empty(self.num_envs, dtype=np.float32)
        groups: dict[int, list[int]] = {}
        for i, env in enumerate(base):
            groups.setdefault(id(env.reward), []).append(i)
        for members in groups.values():
            spec = base[members[0]].reward
            if len(members) == self.num_envs:
                rewards[:] = compute_reward(spec, metrics)
            else:
                sub = {k: v[members] for k, v in metrics.items()}
                rewards[members] = compute_reward(spec, sub)

        rows = metrics_rows(metrics)
        dones = np.ones(self.num_envs, dtype=bool)
        if self.wrapped:
            plans32 = plans.astype(np.float32)
            infos: list[dict[str, Any]] = []
            observations: list[Any] = [None] * self.num_envs
            for i, env in enumerate(self.envs):
                base[i]._pending = (plans32[i], rows[i], float(rewards[i]))
                obs, reward, terminated, truncated, info = env.step(plans32[i])
                rewards[i], dones[i] = reward, terminated or truncated
                info["TimeLimit.truncated"] = truncated and not terminated
                if dones[i]:
                    info["terminal_observation"] = obs
                    observations[i] = self._reset_env(i, None, None)
                else:
                    observations[i] = obs
                infos.append(info)
            return self._stack(observations), rewards, dones, infos
        # each episode ends: its info is DrivingEnv.step's (the sub-env's last plan and metrics are then cleared by the
        # auto-reset, so they are not set); the terminal observations are the rows of the batch the episodes started from
        terminal = self._obs_rows(self._obs_batch)
        _, human = self.store.rows([env.scene_seed for env in base], None)  # type: ignore[misc]
        infos = [
            {**env._info(human[i]), "metrics": rows[i], "TimeLimit.truncated": False, "terminal_observation": terminal[i]}
            for i, env in enumerate(base)
        ]
        # auto-reset: the next scene comes from each sub-env's np_random
        self._start_episodes([None] * self.num_envs, [None] * self.num_envs)
        return self._returned(), rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            gym.logger.warn(f"The render mode is {self.render_mode}, but get_images() needs 'rgb_array'")
            return [None for _ in self.envs]
        return [env.render() for env in self.envs]  # type: ignore[misc]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [env.get_wrapper_attr(attr_name) for env in self._get_target_envs(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for i in self._get_indices(indices):
            if attr_name == "reward":
                self._base[i].set_reward(value)
            else:
                setattr(self.envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return [env.get_wrapper_attr(method_name)(*method_args, **method_kwargs) for env in self._get_target_envs(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        from stable_baselines3.common import env_util

        return [env_util.is_wrapped(env, wrapper_class) for env in self._get_target_envs(indices)]

    def _get_target_envs(self, indices: VecEnvIndices) -> list[gym.Env]:
        return [self.envs[i] for i in self._get_indices(indices)]

    def __deepcopy__(self, memo: dict[int, Any]) -> DrivingVecEnv:
        """Copies share the (read-only) scene store; per-sub-env state is copied."""
        return deepcopy_sharing(self, memo, self.store, self.scorer)
