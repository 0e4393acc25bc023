"""Group Relative Policy Optimisation (GRPO) on the Stable-Baselines3 API.

GRPO (Shao et al., 2024, DeepSeekMath) replaces PPO's critic by a group baseline: for every *query* (start
state) it samples ``group_size`` episodes from the identical state, and the advantage of an episode is its
return relative to the group, ``(R - mean_g) / (std_g + eps)``. The loss is PPO's clipped surrogate minus a
KL penalty to a frozen reference policy::

    ratio     = exp(log pi(a|s) - log pi_old(a|s))
    surrogate = min(ratio * A, clip(ratio, 1 - clip_range, 1 + clip_range_high) * A)
    kl        = exp(log pi_ref - log pi) - (log pi_ref - log pi) - 1          (k3 estimator)
    loss      = -(surrogate - beta * kl)        aggregated per token as ``loss_type`` says

The algorithm sees policies only through :class:`sb3_rtw.policies.PlannerPolicy`, so Gaussian, token and
diffusion planners all train with it unchanged. See docs/grpo.md.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import math
import operator
import os
import pathlib
import sys
import time
import warnings
from collections.abc import Iterable, Iterator
from typing import Any, ClassVar, TypeVar

import cloudpickle
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback, ProgressBarCallback
from stable_baselines3.common.logger import HumanOutputFormat, Logger
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import FloatSchedule, obs_as_tensor, safe_mean
from stable_baselines3.common.vec_env import VecEnv

from sb3_rtw.buffers import GroupRolloutBuffer, group_advantages, group_spread, multi_objective_advantages
from sb3_rtw.grpo_params import FOREIGN_NAMES, KL_ESTIMATORS, LOSS_TYPES, check_params, unexpected_keywords
from sb3_rtw.policies import POLICY_ALIASES, PlannerPolicy, RunWalkPolicy, resolve_optimizer_class
from sb3_rtw.replay import GroupReplay, env_query_seeds, take_row, unwrap_base_vec_env
from sb3_rtw.rewards import REWARD_COMPONENTS_KEY

SelfGRPO = TypeVar("SelfGRPO", bound="GRPO")

#: log-ratios are clamped into [-MAX_LOG_RATIO, MAX_LOG_RATIO] before exp() so that it cannot overflow
MAX_LOG_RATIO = 20.0


class GRPO(BaseAlgorithm):
    """Group Relative Policy Optimisation, a drop-in for PPO without a critic.

    Every update samples ``batch_size`` queries and ``group_size`` episodes per query, all members of a query
    starting from the identical state (replayed by seed or by cloning the sub-env, see
    :mod:`sb3_rtw.replay`). Episodes are scheduled onto the ``n_envs`` slots of the VecEnv in waves
    (``n_envs`` need not equal ``group_size``); a slot whose episode ended keeps stepping until the wave ends
    and those steps are discarded (see docs/grpo.md for the cost).

    :param policy: the policy (a :class:`PlannerPolicy` subclass or an alias: "RunWalkPolicy", "MlpPolicy",
        "CnnPolicy", "MultiInputPolicy", ...)
    :param env: the environment to learn from (if registered in Gym, can be str)
    :param learning_rate: learning rate, constant or a schedule of the remaining progress (1 -> 0)
    :param group_size: episodes sampled per query (G >= 2)
    :param batch_size: queries per update (so ``batch_size * group_size`` episodes per update); not PPO's
        ``batch_size``, which is the minibatch (here ``minibatch_size``)
    :param n_epochs: optimisation passes over each batch (GRPO's mu)
    :param minibatch_size: env steps per gradient step; None uses the whole batch in one step
    :param clip_range: lower clipping epsilon, ratio >= 1 - clip_range (constant or schedule)
    :param clip_range_high: upper clipping epsilon, ratio <= 1 + clip_range_high (asymmetric clipping,
        "clip-higher"); None uses ``clip_range`` (constant or schedule)
    :param beta: weight of the KL penalty to the reference policy; 0 keeps no reference. May be changed
        between updates (``model.beta = ...``)
    :param loss_type: how per-token terms are averaged: "grpo" (mean over each sample's tokens, then over
        samples), "bnpo" (sum over the minibatch's tokens / their count), "dr_grpo" (sum / (minibatch_size *
        n_tokens), a constant), "dapo" (sum / the number of tokens in the whole batch, as TRL's "dapo")
    :param scale_rewards: advantage scaling: "group" (group std), "batch" (batch std), "none" (centred only);
        TRL's booleans are accepted (True is "group", False is "none")
    :param advantage_eps: added to the std when scaling advantages
    :param max_grad_norm: gradient clipping norm (None: no clipping; the norm is logged either way)
    :param kl_estimator: the KL term of the loss: "k3" (the estimator on the sampled outputs, as in GRPO) or
        "exact" (the policy's closed-form KL, ``policy.kl``). Both are logged whenever a reference exists
    :param ent_coef: entropy bonus coefficient (0: entropy only logged)
    :param replay: how group members get identical starts: "auto", "seed" or "clone" (see :mod:`sb3_rtw.replay`)
    :param dynamic_sampling: DAPO's dynamic sampling: None (train on every group), "filter" (drop the groups whose
        reward spread is at most ``dynamic_sampling_std``: they have zero advantage) or "resample" (collect fresh
        queries until the rollout holds ``batch_size`` informative groups, then drop the rest)
    :param dynamic_sampling_std: the largest within-group standard deviation of the return that counts as no spread
        (0: only all-equal groups; raise it for continuous rewards)
    :param max_resample_rollouts: with "resample", the most extra query batches collected per update (each of the
        missing groups divided by the informative share seen so far, at most ``batch_size`` queries)
    :param importance_sampling_level: "token" (one ratio per token, PPO / GRPO) or "sequence" (GSPO: one ratio per
        sample, the geometric mean of its per-token ratios, clipped per sample)
    :param reward_weights: weights of the reward components the env reports in ``info["reward_components"]``
        (name -> weight, 1.0 for a name it lacks), used by ``multi_objective_aggregation="normalize_then_sum"``
    :param multi_objective_aggregation: with reward components: "sum_then_normalize" (the group advantage of the
        episode return, which the stage wrapper makes the weighted sum) or "normalize_then_sum" (GDPO: each
        component normalised within its group, weighted, summed, then normalised over the batch)
    :param sync_ref_model: move the KL reference towards the policy every ``ref_model_sync_steps`` optimizer steps
        (TRL's reference sync): ``ref <- alpha * policy + (1 - alpha) * ref``
    :param ref_model_sync_steps: optimizer steps between reference syncs
    :param ref_model_mixup_alpha: ``alpha`` of the reference sync, in [0, 1]
    :param stats_window_size: window size for the rollout logging (Monitor episode returns)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments passed to the policy on creation
    :param verbose: verbosity level: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed for the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run ("auto": GPU if possible)
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    :param kwargs: refused with a ``TypeError``; for a TRL ``GRPOConfig`` or SB3 ``PPO`` name the error names
        GRPO's equivalent (:data:`FOREIGN_NAMES`, docs/grpo.md)
    """

    policy_aliases: ClassVar[dict[str, type[PlannerPolicy]]] = POLICY_ALIASES  # type: ignore[assignment]
    policy: PlannerPolicy

    def __init__(
        self,
        policy: str | type[PlannerPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 3e-4,
        group_size: int = 8,
        batch_size: int = 32,
        n_epochs: int = 1,
        minibatch_size: int | None = None,
        clip_range: float | Schedule = 0.2,
        clip_range_high: float | Schedule | None = None,
        beta: float = 0.04,
        loss_type: str = "grpo",
        scale_rewards: str = "group",
        advantage_eps: float = 1e-4,
        max_grad_norm: float | None = 1.0,
        kl_estimator: str = "k3",
        ent_coef: float = 0.0,
        replay: str = "auto",
        dynamic_sampling: str | None = None,
        dynamic_sampling_std: float = 0.0,
        max_resample_rollouts: int = 4,
        importance_sampling_level: str = "token",
        reward_weights: dict[str, float] | None = None,
        multi_objective_aggregation: str = "sum_then_normalize",
        sync_ref_model: bool = False,
        ref_model_sync_steps: int = 512,
        ref_model_mixup_alpha: float = 0.6,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        if kwargs:
            raise TypeError(unexpected_keywords(kwargs))
        if isinstance(scale_rewards, (bool, np.bool_)):  # TRL's GRPOConfig spelling
            scale_rewards = "group" if scale_rewards else "none"
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            monitor_wrapper=True,
            seed=seed,
            supported_action_spaces=(spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary),
        )
        check_params(
            group_size=group_size,
            batch_size=batch_size,
            n_epochs=n_epochs,
            minibatch_size=minibatch_size,
            clip_range=clip_range,
            clip_range_high=clip_range_high,
            beta=beta,
            loss_type=loss_type,
            scale_rewards=scale_rewards,
            advantage_eps=advantage_eps,
            max_grad_norm=max_grad_norm,
            kl_estimator=kl_estimator,
            ent_coef=ent_coef,
            replay=replay,
            dynamic_sampling=dynamic_sampling,
            dynamic_sampling_std=dynamic_sampling_std,
            max_resample_rollouts=max_resample_rollouts,
            importance_sampling_level=importance_sampling_level,
            reward_weights=reward_weights,
            multi_objective_aggregation=multi_objective_aggregation,
            sync_ref_model=sync_ref_model,
            ref_model_sync_steps=ref_model_sync_steps,
            ref_model_mixup_alpha=ref_model_mixup_alpha,
        )
        if _takes_noise(self.policy_class):
            # recorded, so that a model saved before RunWalkPolicy had the option (smooth noise by default for
            # trajectory actions) is told apart on load and keeps the independent noise it was trained with
            self.policy_kwargs = {"noise": "auto", **self.policy_kwargs}
        self.group_size = int(group_size)
        self.batch_size = int(batch_size)
        self.n_epochs = int(n_epochs)
        self.minibatch_size = None if minibatch_size is None else int(minibatch_size)
        self.clip_range = clip_range
        self.clip_range_high = clip_range_high
        self.beta = float(beta)
        self.loss_type = loss_type
        self.scale_rewards = scale_rewards
        self.advantage_eps = float(advantage_eps)
        self.max_grad_norm = max_grad_norm
        self.kl_estimator = kl_estimator
        self.ent_coef = float(ent_coef)
        self.replay = replay
        self.dynamic_sampling = dynamic_sampling
        self.dynamic_sampling_std = float(dynamic_sampling_std)
        self.max_resample_rollouts = int(max_resample_rollouts)
        self.importance_sampling_level = importance_sampling_level
        self.reward_weights = None if reward_weights is None else {str(k): float(v) for k, v in reward_weights.items()}
        self.multi_objective_aggregation = multi_objective_aggregation
        self.sync_ref_model = bool(sync_ref_model)
        self.ref_model_sync_steps = int(ref_model_sync_steps)
        self.ref_model_mixup_alpha = float(ref_model_mixup_alpha)

        self.ref_policy: PlannerPolicy | None = None
        #: state of a stage schedule (sb3_rtw.schedule), saved with the model
        self.schedule_state: dict | None = None
        #: completed passes over the env's query seeds, and fractional epochs done
        self.current_epoch = 0
        self.epoch_progress = 0.0
        #: (batch_size, group_size) episode returns and final info["metrics"] of the last rollout
        self.last_group_rewards: np.ndarray | None = None
        self.last_group_metrics: dict[str, np.ndarray] = {}
        #: (batch_size, group_size) episode returns of each reward component the env reported (info["reward_components"])
        self.last_group_components: dict[str, np.ndarray] = {}
        self._epoch_order: np.ndarray | None = None
        self._epoch_pos = 0
        self._query_seeds_key: str | None = None
        #: mean episode length of the last rollout (sizes the last update of a learn() call to its budget)
        self._episode_length_estimate = 1.0
        #: while a rollout is collected: the model's state at its start (what a save during the rollout writes)
        self._rollout_start: dict[str, Any] | None = None
        self._has_ref_policy: bool | None = None
        self._schedule_state_blob: bytes | None = None
        self._replay: GroupReplay | None = None

        if _init_setup_model:
            self._setup_model()

    # ---------------------------------------------------------------- setup
    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        # on load the saved generator (restored before _setup_model) is kept, so a resumed run continues its stream
        self._rng = getattr(self, "_rng", None) or np.random.default_rng(self.seed)

        if _takes_noise(self.policy_class) and "noise" not in self.policy_kwargs:  # saved before the noise option
            self.policy_kwargs = {**self.policy_kwargs, "noise": "independent"}
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        )
        if not isinstance(self.policy, PlannerPolicy):
            raise TypeError(
                f"policy: GRPO needs a PlannerPolicy (sample / log_prob / kl), got {type(self.policy).__name__}; "
                f"use one of {sorted(self.policy_aliases)}"
            )
        self.policy = self.policy.to(self.device)

        self.clip_range = FloatSchedule(self.clip_range)
        if self.clip_range_high is not None:
            self.clip_range_high = FloatSchedule(self.clip_range_high)

        if self._schedule_state_blob is not None:  # on load: restore the schedule state exactly (not via JSON)
            self.schedule_state = cloudpickle.loads(self._schedule_state_blob)
            self._schedule_state_blob = None
        # On load, `_has_ref_policy` comes from the saved data and says whether the zip holds reference weights
        make_ref = self.beta > 0 if self._has_ref_policy is None else self._has_ref_policy
        self.ref_policy = None
        if make_ref:
            self.reanchor_reference()

        self.rollout_buffer = GroupRolloutBuffer(
            self.observation_space, self.policy.raw_shape, self.policy.raw_dtype, self.policy.n_tokens, self.device
        )
        self._replay = None

    def reset_optimizer(
        self, optimizer_class: type[th.optim.Optimizer] | str | None = None, optimizer_kwargs: dict[str, Any] | None = None
    ) -> None:
        """Give the policy a fresh optimizer (no moments, step 0), as a training run restarted from a checkpoint has.

        The stage schedule calls it at the start of a stage with ``reset_optimizer=True`` (the paper's release starts
        Walk from the merged Run checkpoint with a new optimizer). The class and its arguments default to the
        policy's; others (e.g. ``"adamw"``, ``{"weight_decay": 0.01}``) are recorded in ``policy_kwargs``, so that
        ``save`` / ``load`` rebuild the same optimizer.

        :param optimizer_class: an optimizer class or name (:func:`sb3_rtw.policies.resolve_optimizer_class`);
            None keeps the policy's
        :param optimizer_kwargs: its keyword arguments without the learning rate; None keeps the policy's
        """
        policy = self.policy
        cls = policy.optimizer_class if optimizer_class is None else resolve_optimizer_class(optimizer_class)
        kwargs = dict(policy.optimizer_kwargs if optimizer_kwargs is None else optimizer_kwargs)
        policy.optimizer_class, policy.optimizer_kwargs = cls, kwargs
        policy.optimizer = cls(policy.parameters(), lr=self.lr_schedule(self._current_progress_remaining), **kwargs)
        if optimizer_class is not None or optimizer_kwargs is not None:
            self.policy_kwargs = {**self.policy_kwargs, "optimizer_class": cls, "optimizer_kwargs": kwargs}

    def reanchor_reference(self, alpha: float = 1.0) -> None:
        """Move the KL reference to the current policy: ``ref <- alpha * policy + (1 - alpha) * ref`` per weight.

        ``alpha=1`` (default) makes it a frozen copy of the policy (created if there is none yet), as the stage
        schedule does at a switch; ``sync_ref_model=True`` calls it every ``ref_model_sync_steps`` optimizer steps
        with ``alpha=ref_model_mixup_alpha`` (TRL's reference sync).

        :param alpha: the policy's share in the new reference weights, in [0, 1]
        """
        if not (0.0 <= float(alpha) <= 1.0):
            raise ValueError(f"alpha must be in [0, 1] (1: copy the policy), got {alpha!r}")
        if self.ref_policy is None:
            ref = copy.deepcopy(self.policy)
            ref.optimizer = None  # type: ignore[assignment]
            ref.requires_grad_(False)
            ref.set_training_mode(False)
            self.ref_policy = ref
        elif alpha == 1.0:
            self.ref_policy.load_state_dict(self.policy.state_dict())
        else:
            with th.no_grad():
                policy_state = self.policy.state_dict()
                for name, ref_value in self.ref_policy.state_dict().items():
                    value = policy_state[name]
                    if ref_value.is_floating_point():
                        ref_value.mul_(1.0 - alpha).add_(value, alpha=alpha)
                    else:
                        ref_value.copy_(value)

    # --------------------------------------------------------- save / load
    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "ref_policy", "_replay", "rollout_buffer", "_rollout_start"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"]
        if self.ref_policy is not None:
            state_dicts.append("ref_policy")
        return state_dicts, []

    def save(
        self,
        path: str | pathlib.Path | Any,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save the model (policy, optimizer, reference policy, schedule state) to a zip file, atomically.

        A path is written to a temporary file in the same folder first and moved into place with
        ``os.replace``, so a crash mid-save never corrupts an existing file. Non-finite weights are never saved.

        :param path: path (``.zip`` is appended when it has no suffix, as SB3 does) or a file-like object
        :param exclude: attributes to exclude in addition to the default ones
        :param include: attributes to include even if excluded by default
        """
        modules = {"policy": self.policy, "ref_policy": self.ref_policy}
        for name, module in modules.items():
            if module is None:
                continue
            for param_name, param in module.named_parameters():
                if not th.isfinite(param).all():
                    raise ValueError(f"GRPO.save: refusing to save non-finite weights ({name}.{param_name} has NaN/inf)")
        self._has_ref_policy = self.ref_policy is not None
        exclude = {*(exclude or []), "schedule_state"}
        with self._as_at_rollout_start() as schedule_state:
            # SB3 stores plain attributes as JSON when it can (tuples would come back as lists): pickle the schedule
            # state into bytes, which SB3 stores with cloudpickle, so that it is restored exactly
            self._schedule_state_blob = cloudpickle.dumps(schedule_state)
            try:
                self._save_atomically(path, exclude, include)
            finally:
                self._schedule_state_blob = None

    def _save_atomically(self, path: str | pathlib.Path | Any, exclude: set[str], include: Iterable[str] | None) -> None:
        """SB3's save, to a temporary file in the target's folder that then replaces the target (a file-like object
        is written directly)."""
        if not isinstance(path, (str, pathlib.Path)):
            super().save(path, exclude=exclude, include=include)
            return
        final = pathlib.Path(path)
        if final.suffix == "":
            final = final.with_suffix(".zip")
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.with_name(f".{final.stem}.tmp-{os.getpid()}-{time.monotonic_ns()}.zip")
        try:
            super().save(tmp, exclude=exclude, include=include)
            os.replace(tmp, final)
        finally:
            if tmp.exists():
                tmp.unlink()

    @contextlib.contextmanager
    def _as_at_rollout_start(self) -> Iterator[Any]:
        """Within the block, the rollout counters are those at the start of the rollout in progress (if any), and
        the value yielded is the schedule state then; the live values come back afterwards.

        A save during a rollout (a CheckpointCallback, a stage-end save, Ctrl-C) writes this state: the rollout is
        not trained on yet, so the loaded model collects it again (same queries, same counters).
        """
        start = self._rollout_start
        if start is None:
            yield self.schedule_state
            return
        live = {name: getattr(self, name) for name in start["counters"]}
        self._set_counters(start["counters"])
        try:
            yield start.get("schedule_state", self.schedule_state)
        finally:
            self._set_counters(live)

    def _set_counters(self, counters: dict[str, Any]) -> None:
        for name, value in counters.items():
            setattr(self, name, value)

    # ------------------------------------------------------------- rollout
    def _get_replay(self, env: VecEnv) -> GroupReplay:
        base = unwrap_base_vec_env(env)
        if self._replay is None or self._replay.base_env is not base:
            self._replay = GroupReplay(env, self.replay)
            if self.verbose >= 1:
                print(f"GRPO: group replay by {self._replay.mode}")
        return self._replay

    def _next_query_seeds(self, env: VecEnv, n_queries: int | None = None) -> np.ndarray:
        """Seeds of the next ``n_queries`` (default ``batch_size``) queries: epochs over ``query_seeds`` if exposed,
        else random draws."""
        n_queries = self.batch_size if n_queries is None else int(n_queries)
        seeds = env_query_seeds(env)
        if seeds is None:
            self._query_seeds_key = None
            return self._rng.integers(0, 2**31 - 1, size=n_queries)
        key = query_seeds_key(seeds)
        if key != self._query_seeds_key:
            self._query_seeds_key = key
            self._epoch_order, self._epoch_pos = None, 0
        out: list[np.ndarray] = []
        needed = n_queries
        while needed > 0:
            if self._epoch_order is None:
                self._epoch_order, self._epoch_pos = self._rng.permutation(len(seeds)), 0
            take = min(needed, len(seeds) - self._epoch_pos)
            out.append(seeds[self._epoch_order[self._epoch_pos : self._epoch_pos + take]])
            self._epoch_pos += take
            needed -= take
            if self._epoch_pos >= len(seeds):
                self.current_epoch += 1
                self._epoch_order, self._epoch_pos = None, 0
        self.epoch_progress = self.current_epoch + self._epoch_pos / len(seeds)
        return np.concatenate(out)

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback) -> bool:
        """Collect ``batch_size * group_size`` episodes in waves over the env slots and compute group advantages.

        :param env: the training environment (read fresh from ``self.env`` by :meth:`learn`)
        :param callback: called at every vec-env step (``on_step``) and at rollout start / end
        :return: False if a callback stopped training
        """
        self._rollout_start = {"counters": {name: copy.deepcopy(getattr(self, name)) for name in _ROLLOUT_COUNTERS}}
        try:
            done = self._collect_rollouts(env, callback)
        except BaseException:
            self._abort_rollout()
            raise
        if not done:
            self._abort_rollout()
        self._rollout_start = None
        return done

    def _abort_rollout(self) -> None:
        """Put the counters back to the start of a rollout that was cut short (it is not trained on, nor counted)."""
        if self._rollout_start is not None:
            self._set_counters(self._rollout_start["counters"])
            self._rollout_start = None

    def _rollout_queries(self) -> int:
        """Queries of the next rollout: ``batch_size``, or fewer for the last one of a learn() call, so that it
        collects about the timesteps left in the budget (exactly, in whole groups, for one-step episodes)."""
        remaining = int(getattr(self, "_total_timesteps", 0)) - int(self.num_timesteps)
        if remaining <= 0:
            return self.batch_size
        per_query = self.group_size * max(1.0, float(self._episode_length_estimate))
        return int(min(self.batch_size, max(1, math.ceil(remaining / per_query - 1e-9))))

    def _collect_rollouts(self, env: VecEnv, callback: BaseCallback) -> bool:
        self.policy.set_training_mode(False)
        replay = self._get_replay(env)
        buffer = self.rollout_buffer
        buffer.reset()
        n_queries = self._rollout_queries()
        groups = _RolloutGroups(self.group_size)

        callback.on_rollout_start()
        # after the callbacks' rollout-start work (a stage switch): the schedule state a save during the rollout writes
        self._rollout_start["schedule_state"] = copy.deepcopy(self.schedule_state)  # type: ignore[index]
        # dynamic sampling (DAPO): "resample" collects fresh queries until the batch holds n_queries informative
        # groups, at most max_resample_rollouts extra times; "filter" and "resample" then drop the other groups
        resample_rollouts, n_next = 0, n_queries
        while True:
            query_seeds = self._next_query_seeds(env, n_next)
            if not self._collect_groups(env, callback, replay, query_seeds, groups):
                return False
            informative_mask = self._informative_groups(groups)
            informative = int(informative_mask.sum())
            if self.dynamic_sampling != "resample" or informative >= n_queries:
                break
            if resample_rollouts >= self.max_resample_rollouts:
                break
            resample_rollouts += 1
            # the next batch: the missing groups at the informative share seen so far, at most n_queries queries
            share = max(informative, 1) / groups.n_groups
            n_next = int(min(n_queries, math.ceil((n_queries - informative) / share)))

        buffer.finalize()
        group_returns = groups.returns()
        components = groups.components()
        advantages, zero_std = self._advantages(group_returns, components)
        keep = np.ones(len(group_returns), dtype=bool)
        if self.dynamic_sampling is not None:
            keep = informative_mask.copy()
            if self.dynamic_sampling == "resample":  # the first n_queries informative groups, as DAPO fills its batch
                keep[np.flatnonzero(keep)[n_queries:]] = False
            buffer.keep_groups(keep, self.group_size)
            if keep.any():  # re-normalise over the kept groups where the scaling is batch-wide
                advantages, _ = self._advantages(group_returns[keep], {k: v[keep] for k, v in components.items()})
            else:
                advantages = np.zeros((0, self.group_size))
        if buffer.size > 0:
            buffer.compute_advantages(advantages, self.group_size)
        self.last_group_rewards = group_returns
        self.last_group_metrics = groups.metrics()
        self.last_group_components = components
        self._episode_length_estimate = float(np.mean(groups.lengths()))

        n_groups = len(group_returns)
        self.logger.record("rollout/reward_std", float(np.mean(group_returns.std(axis=1, ddof=1))))
        self.logger.record("rollout/frac_reward_zero_std", float(np.mean(zero_std)))
        self.logger.record("rollout/group_ep_rew_mean", float(np.mean(group_returns)))
        self.logger.record("rollout/group_ep_len_mean", float(np.mean(groups.lengths())))
        self.logger.record("rollout/discarded_step_frac", groups.n_discarded / max(1, groups.n_discarded + groups.n_steps))
        if self.dynamic_sampling is not None:
            self.logger.record("rollout/frac_groups_dropped", float(1.0 - keep.sum() / n_groups))
            self.logger.record("rollout/resample_rollouts", resample_rollouts)
            self.logger.record("rollout/frac_groups_resampled", float((n_groups - n_queries) / n_groups))
        if self._query_seeds_key is not None:
            self.logger.record("rollout/epoch", self.epoch_progress)
        for key, mean in _nanmeans(self.last_group_metrics).items():
            self.logger.record(f"rollout/{key}", mean)
        for name, value in components.items():
            self.logger.record(f"rollout/reward/{name}_mean", float(np.mean(value)))
            self.logger.record(f"rollout/reward/{name}_std", float(np.std(value, ddof=1)) if value.size > 1 else 0.0)

        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _collect_groups(
        self, env: VecEnv, callback: BaseCallback, replay: GroupReplay, query_seeds: np.ndarray, groups: _RolloutGroups
    ) -> bool:
        """Run ``group_size`` episodes of every query in ``query_seeds``, in waves over the env slots, into the
        rollout buffer and ``groups`` (episode ids continue after the groups already collected this rollout).

        :return: False if a callback stopped training
        """
        buffer = self.rollout_buffer
        n_slots, group_size = env.num_envs, self.group_size
        first_episode = groups.add_queries(len(query_seeds))
        n_episodes = len(query_seeds) * group_size
        replay.begin_rollout()
        for wave_start in range(0, n_episodes, n_slots):
            wave_episodes = np.arange(wave_start, min(wave_start + n_slots, n_episodes))
            slot_episode = np.full(n_slots, -1, dtype=np.int64)
            slot_episode[: len(wave_episodes)] = wave_episodes
            slot_queries = [int(e) // group_size if e >= 0 else None for e in slot_episode]
            obs = replay.reset_wave(env, slot_queries, query_seeds)
            active = slot_episode >= 0
            while active.any():
                with th.no_grad():
                    obs_tensor = obs_as_tensor(obs, self.device)
                    raw, actions, log_prob = self.policy.sample(obs_tensor)
                clipped_actions = actions.cpu().numpy()
                if isinstance(self.action_space, spaces.Box):
                    clipped_actions = np.clip(clipped_actions, self.action_space.low, self.action_space.high)
                new_obs, rewards, dones, infos = env.step(clipped_actions)

                slots = np.flatnonzero(active)
                episodes = first_episode + slot_episode[slots]
                if len(slots) == n_slots:  # every slot: the buffer copies the whole batch
                    buffer.add(obs, raw, log_prob, episodes)
                else:
                    slot_index = th.as_tensor(slots, device=raw.device)
                    buffer.add(take_row(obs, slots), raw[slot_index], log_prob[slot_index], episodes)
                groups.add_steps(episodes, rewards[slots], [infos[slot] for slot in slots])
                self.num_timesteps += len(slots)
                groups.n_discarded += n_slots - len(slots)

                finished = slots[dones[slots]]
                groups.end_episodes(first_episode + slot_episode[finished], [infos[slot].get("metrics") for slot in finished])
                active[finished] = False
                self._update_info_buffer([infos[slot] for slot in finished], dones[finished])

                callback.update_locals(locals())
                if not callback.on_step():
                    return False
                obs = new_obs
        return True

    def _informative_groups(self, groups: _RolloutGroups) -> np.ndarray:
        """Whether each collected group has a reward spread above ``dynamic_sampling_std`` (the spread of the return,
        or under ``normalize_then_sum`` the largest spread of a reward component)."""
        components = groups.components() if self.multi_objective_aggregation == "normalize_then_sum" else {}
        spreads = [group_spread(value) for value in components.values()] or [group_spread(groups.returns())]
        return np.max(spreads, axis=0) > self.dynamic_sampling_std

    def _advantages(self, group_returns: np.ndarray, components: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Group advantages ``(n_groups, group_size)`` and the zero-spread mask of the returns; under
        ``multi_objective_aggregation="normalize_then_sum"`` with reward components, GDPO's advantages."""
        advantages, zero_std = group_advantages(group_returns, self.scale_rewards, self.advantage_eps)
        if self.multi_objective_aggregation == "normalize_then_sum" and components:
            advantages = multi_objective_advantages(components, self.reward_weights, self.scale_rewards, self.advantage_eps)
        return advantages, zero_std

    # --------------------------------------------------------------- train
    def train(self) -> None:
        """One GRPO update: ``n_epochs`` passes of clipped-surrogate-minus-KL steps over the collected batch."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        progress = self._current_progress_remaining
        clip_low = self.clip_range(progress)  # type: ignore[operator]
        clip_high = clip_low if self.clip_range_high is None else self.clip_range_high(progress)  # type: ignore[operator]
        beta = float(self.beta)
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        if beta > 0 and self.ref_policy is None:
            warnings.warn("GRPO: beta > 0 but there was no reference policy; anchoring it at the current policy")
            self.reanchor_reference()
        buffer = self.rollout_buffer
        ref_policy = self.ref_policy

        kl_in_loss = self.kl_estimator == "exact" and beta > 0
        if ref_policy is not None:
            chunk = self.minibatch_size or 4096
            # where every gradient step takes the whole batch (so the reference's outputs on it are those of the one
            # chunk below, rows reordered), the logged exact KL reuses them instead of running the reference again
            keep_outputs = (
                not kl_in_loss and not self.sync_ref_model and buffer.size <= min(chunk, self.minibatch_size or buffer.size)
            )
            ref_log_prob = th.empty_like(buffer.old_log_prob)  # type: ignore[arg-type]
            buffer.ref_outputs = None
            with th.no_grad():
                for sl, samples in buffer.iterate_in_order(chunk):
                    outputs = ref_policy.distribution_outputs(samples.observations, samples.raw) if keep_outputs else None
                    if outputs is None:
                        ref_log_prob[sl] = ref_policy.log_prob(samples.observations, samples.raw)
                    else:
                        ref_log_prob[sl] = ref_policy.log_prob_from_outputs(outputs, samples.raw)
                        buffer.ref_outputs = outputs
            buffer.ref_log_prob = ref_log_prob

        n_tokens = self.policy.n_tokens
        nominal_samples = self.minibatch_size or buffer.size
        batch_tokens = buffer.size * n_tokens  # loss_type="dapo": the tokens of the whole batch
        stats: dict[str, list[float]] = {
            key: []
            for key in (
                "loss",
                "policy_loss",
                "kl_ref",
                "kl_ref_exact",
                "approx_kl",
                "clip_fraction",
                "clip_ratio_low",
                "clip_ratio_high",
                "entropy",
                "grad_norm",
            )
        }
        # effective samples: the env steps of the update whose advantage is not zero (the others give no gradient)
        self.logger.record("train/effective_samples", int((buffer.advantages != 0).sum()) if buffer.size else 0)
        if buffer.size == 0:  # dynamic sampling dropped every group: nothing to learn from this rollout
            self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
            return
        for _ in range(self.n_epochs):
            for batch in buffer.get(self.minibatch_size, self._rng):
                kl_exact = None
                if ref_policy is not None and not kl_in_loss:
                    # the exact KL is only logged: computed without gradient from the policy's forward pass of the loss
                    log_prob, entropy, kl_exact = self.policy.log_prob_entropy_and_kl(
                        batch.observations, batch.raw, ref_policy, batch.ref_outputs
                    )
                else:
                    log_prob, entropy = self.policy.log_prob_and_entropy(batch.observations, batch.raw)
                advantages = batch.advantages.unsqueeze(1)  # (samples, 1)
                log_ratio = importance_log_ratio(log_prob, batch.old_log_prob, self.importance_sampling_level)
                ratio = th.exp(log_ratio)
                clipped_ratio = th.clamp(ratio, 1.0 - clip_low, 1.0 + clip_high)
                surrogate = th.min(ratio * advantages, clipped_ratio * advantages).expand(-1, n_tokens)

                kl_k3 = None
                if ref_policy is not None:
                    ref_log_ratio = th.clamp(batch.ref_log_prob - log_prob, -MAX_LOG_RATIO, MAX_LOG_RATIO)  # type: ignore[operator]
                    kl_k3 = th.exp(ref_log_ratio) - ref_log_ratio - 1.0
                    if kl_exact is None:  # in the loss: with its own forward pass, as the gradient needs
                        kl_exact = self.policy.kl(batch.observations, batch.raw, ref_policy)
                    kl = kl_exact if self.kl_estimator == "exact" else kl_k3
                    per_token_loss = -(surrogate - beta * kl)
                else:
                    per_token_loss = -surrogate

                loss = self._aggregate(per_token_loss, nominal_samples, n_tokens, batch_tokens)
                policy_loss = self._aggregate(-surrogate, nominal_samples, n_tokens, batch_tokens)
                if self.ent_coef > 0 and entropy is not None:
                    loss = loss - self.ent_coef * entropy.mean()

                if not th.isfinite(loss):
                    raise RuntimeError(
                        f"GRPO: the loss became non-finite ({loss.item()}) at update {self._n_updates + 1} "
                        f"(timestep {self.num_timesteps}); training stopped, weights were not updated. Lower the "
                        "learning rate, check the rewards for NaN/inf, or raise log_std_init's floor."
                    )
                self.policy.optimizer.zero_grad()
                loss.backward()
                max_norm = float("inf") if self.max_grad_norm is None else self.max_grad_norm
                grad_norm = th.nn.utils.clip_grad_norm_(self.policy.parameters(), max_norm)
                self.policy.optimizer.step()
                self._n_updates += 1
                if self.sync_ref_model and self.ref_policy is not None and self._n_updates % self.ref_model_sync_steps == 0:
                    self.reanchor_reference(alpha=self.ref_model_mixup_alpha)  # TRL's sync_ref_model

                with th.no_grad():
                    stats["loss"].append(loss.item())
                    stats["policy_loss"].append(policy_loss.item())
                    stats["approx_kl"].append(((ratio - 1.0) - log_ratio).mean().item())
                    clipped = (ratio < 1.0 - clip_low) | (ratio > 1.0 + clip_high)
                    stats["clip_fraction"].append(clipped.float().mean().item())
                    # where the clip is active (TRL's clip_ratio/low_mean, high_mean): the gradient is cut there
                    stats["clip_ratio_low"].append(((ratio < 1.0 - clip_low) & (advantages < 0)).float().mean().item())
                    stats["clip_ratio_high"].append(((ratio > 1.0 + clip_high) & (advantages > 0)).float().mean().item())
                    stats["grad_norm"].append(float(grad_norm))
                    if kl_k3 is not None and kl_exact is not None:
                        stats["kl_ref"].append(kl_k3.mean().item())
                        stats["kl_ref_exact"].append(kl_exact.mean().item())
                    if entropy is not None:
                        stats["entropy"].append(entropy.mean().item())

        for key, values in stats.items():
            if values:
                self.logger.record(f"train/{key}", float(np.mean(values)))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_low)
        self.logger.record("train/clip_range_high", clip_high)
        self.logger.record("train/beta", beta)

    def _aggregate(
        self, per_token: th.Tensor, nominal_samples: int, n_tokens: int, batch_tokens: int | None = None
    ) -> th.Tensor:
        """Reduce a ``(samples, n_tokens)`` per-token loss to a scalar as ``loss_type`` says (``batch_tokens``: the
        tokens of the whole batch, for "dapo"; None: those of ``per_token``)."""
        if self.loss_type == "grpo":
            return per_token.mean(dim=1).mean()
        if self.loss_type == "bnpo":
            return per_token.sum() / per_token.numel()
        if self.loss_type == "dapo":
            return per_token.sum() / (per_token.numel() if batch_tokens is None else batch_tokens)
        return per_token.sum() / (nominal_samples * n_tokens)

    # --------------------------------------------------------------- learn
    def _update_current_progress_remaining(self, num_timesteps: int, total_timesteps: int) -> None:
        """SB3's progress remaining (1 -> 0), never below 0: a schedule such as ``lambda p: p * lr`` stays >= 0 even
        when the last update of multi-step episodes overshoots the budget (a whole group always completes)."""
        super()._update_current_progress_remaining(num_timesteps, total_timesteps)
        self._current_progress_remaining = min(1.0, max(0.0, self._current_progress_remaining))

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's callback set-up, with a progress bar that counts the transitions trained on (``num_timesteps``).

        SB3's bar adds ``n_envs`` per env step; GRPO discards the steps of slots whose episode already ended, so that
        bar would reach 100 % long before the budget.
        """
        if isinstance(callback, list):
            callback = CallbackList(callback)
        if not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        if progress_bar:
            callback = CallbackList([callback, TimestepsProgressBar()])
        callback.init_callback(self)
        return callback

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        """SB3's ``_setup_learn``, except that logging to stdout only (or not at all) creates no folder.

        Without ``tensorboard_log``, a custom logger or ``$SB3_LOGDIR``, SB3's ``configure_logger`` makes an
        empty ``tempdir/SB3-<date>`` folder at every ``learn()`` call although nothing is written there; GRPO
        uses a folder-less logger with the same outputs instead (stdout when ``verbose >= 1``, else none).
        """
        if self._custom_logger or self.tensorboard_log is not None or os.getenv("SB3_LOGDIR") is not None:
            return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        self._logger = Logger(folder=None, output_formats=[HumanOutputFormat(sys.stdout)] if self.verbose >= 1 else [])
        self._custom_logger = True  # so that super() keeps this logger
        try:
            return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        finally:
            self._custom_logger = False

    def learn(
        self: SelfGRPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "GRPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfGRPO:
        """Train on ``total_timesteps`` valid env transitions.

        An update trains on whole groups: the last update of the call draws only as many queries as the budget
        still needs (``batch_size`` of them otherwise), so one-step episodes end exactly on the budget rounded up to
        a whole group; with multi-step episodes the last group may overshoot it (its length is estimated from the
        previous rollout), and the progress remaining given to schedules never goes below 0.

        :param total_timesteps: number of valid env transitions to train on
        :param callback: callback(s) called at every vec-env step
        :param log_interval: dump the logs every ``log_interval`` updates
        :param tb_log_name: name of the TensorBoard run
        :param reset_num_timesteps: whether to reset the timestep counter
        :param progress_bar: display SB3's progress bar (tqdm / rich)
        :return: the trained model
        """
        iteration = 0
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        assert self.env is not None

        while self.num_timesteps < total_timesteps:
            # read the env fresh: a callback may have wrapped it (e.g. a stage reward wrapper)
            continue_training = self.collect_rollouts(self.env, callback)
            if not continue_training:
                break
            iteration += 1
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            self.train()
            if log_interval is not None and iteration % log_interval == 0:
                self.dump_logs(iteration)

        callback.on_training_end()
        return self

    def dump_logs(self, iteration: int = 0) -> None:
        """Write the logs (SB3 ``OnPolicyAlgorithm`` keys plus GRPO's rollout / train keys)."""
        assert self.ep_info_buffer is not None and self.ep_success_buffer is not None
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        if iteration > 0:
            self.logger.record("time/iterations", iteration, exclude="tensorboard")
        if len(self.ep_info_buffer) > 0 and len(self.ep_info_buffer[0]) > 0:
            self.logger.record("rollout/ep_rew_mean", safe_mean([ep_info["r"] for ep_info in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([ep_info["l"] for ep_info in self.ep_info_buffer]))
        elif self.last_group_rewards is not None:
            self.logger.record("rollout/ep_rew_mean", float(np.mean(self.last_group_rewards)))
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        if len(self.ep_success_buffer) > 0:
            self.logger.record("rollout/success_rate", safe_mean(self.ep_success_buffer))
        self.logger.dump(step=self.num_timesteps)


class TimestepsProgressBar(ProgressBarCallback):
    """SB3's progress bar, advanced by the model's ``num_timesteps`` (valid transitions) instead of ``n_envs`` per
    env step, and never past the budget."""

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self._start = self._last = int(self.model.num_timesteps)

    def _on_step(self) -> bool:
        now = int(self.model.num_timesteps)
        step = min(now, self._start + int(self.pbar.total)) - self._last
        if step > 0:
            self.pbar.update(step)
            self._last += step
        return True


#: the counters a rollout advances before it is trained on: put back when it is cut short, and what a save
#: during a rollout writes (so that a checkpoint never counts a rollout that no update has used)
_ROLLOUT_COUNTERS = (
    "num_timesteps",
    "current_epoch",
    "epoch_progress",
    "_epoch_order",
    "_epoch_pos",
    "_query_seeds_key",
    "_rng",
)


def query_seeds_key(seeds: np.ndarray) -> str:
    """A key of a list of query seeds that is the same in every process (saved with the model).

    GRPO keeps its place in the epoch order while the env's ``query_seeds`` keep this key; a digest of the
    seeds' bytes, not Python's ``hash()``, which is salted per process and would reset the order after a load.
    """
    seeds = np.ascontiguousarray(np.asarray(seeds, dtype=np.int64).reshape(-1))
    return f"{len(seeds)}:{hashlib.sha256(seeds.tobytes()).hexdigest()[:32]}"


def importance_log_ratio(log_prob: th.Tensor, old_log_prob: th.Tensor, level: str = "token") -> th.Tensor:
    """The log importance ratio of ``(samples, n_tokens)`` log-probabilities, clamped to ``[-MAX_LOG_RATIO, MAX_LOG_RATIO]``.

    ``"token"``: one ratio per token, ``log pi - log pi_old`` ``(samples, n_tokens)`` (PPO, GRPO).
    ``"sequence"`` (GSPO): one ratio per sample, the geometric mean of its tokens' ratios,
    ``mean_t(log pi_t - log pi_old_t)`` ``(samples, 1)``; it is clipped per sample. With one token per sample both
    are the same.
    """
    log_ratio = log_prob - old_log_prob
    if level == "sequence":
        log_ratio = log_ratio.mean(dim=1, keepdim=True)
    return th.clamp(log_ratio, -MAX_LOG_RATIO, MAX_LOG_RATIO)


class _RolloutGroups:
    """Per-episode returns, lengths, final metrics and reward components of one rollout's groups (several query
    batches when dynamic sampling resamples). Episode ``e`` belongs to group ``e // group_size``."""

    def __init__(self, group_size: int) -> None:
        self.group_size = group_size
        self.n_episodes = 0
        self._returns = np.zeros(0, dtype=np.float64)
        self._lengths = np.zeros(0, dtype=np.int64)
        self._metrics: dict[str, np.ndarray] = {}
        self._components: dict[str, np.ndarray] = {}
        self.n_steps = 0
        self.n_discarded = 0

    @property
    def n_groups(self) -> int:
        return self.n_episodes // self.group_size

    def add_queries(self, n_queries: int) -> int:
        """Make room for ``n_queries`` more groups; returns the id of their first episode."""
        first, added = self.n_episodes, n_queries * self.group_size
        self.n_episodes += added
        self._returns = np.concatenate([self._returns, np.zeros(added)])
        self._lengths = np.concatenate([self._lengths, np.zeros(added, dtype=np.int64)])
        for store, fill in ((self._metrics, np.nan), (self._components, 0.0)):
            for key in store:
                store[key] = np.concatenate([store[key], np.full(added, fill)])
        return first

    def add_steps(self, episodes: np.ndarray, rewards: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """One env step of the episodes ``episodes``: rewards, and the reward components in ``info``."""
        self._returns[episodes] += rewards
        self._lengths[episodes] += 1
        self.n_steps += len(episodes)
        for episode, info in zip(episodes, infos, strict=True):
            for name, value in (info.get(REWARD_COMPONENTS_KEY) or {}).items():
                if name not in self._components:
                    self._components[name] = np.zeros(self.n_episodes)
                self._components[name][episode] += float(value)

    def end_episodes(self, episodes: np.ndarray, metrics: list[Any]) -> None:
        """Store the numeric entries of the episodes' final ``info["metrics"]`` (NaN where an episode lacks a key).

        One array assignment per key for the episodes that end together (a wave of one-step episodes ends at once).
        """
        rows = [(int(episode), row) for episode, row in zip(episodes, metrics, strict=True) if row]
        if not rows:
            return
        index = np.fromiter((episode for episode, _ in rows), dtype=np.int64, count=len(rows))
        if self._store_table(index, [row for _, row in rows]):
            return
        for key in dict.fromkeys(key for _, row in rows for key in row):
            values = [row.get(key) for _, row in rows]
            try:  # (numpy reads None as NaN: those episodes lack the key, as a missing key does)
                numbers = np.asarray(values, dtype=np.float64)
                keep = np.fromiter((value is not None for value in values), dtype=bool, count=len(values))
            except (TypeError, ValueError):  # a missing or non-numeric entry: element by element
                numbers, keep = np.full(len(rows), np.nan), np.zeros(len(rows), dtype=bool)
                for i, value in enumerate(values):
                    try:
                        numbers[i], keep[i] = float(value), True
                    except (TypeError, ValueError):
                        continue
            if numbers.shape != (len(rows),) or not keep.any():
                continue
            if key not in self._metrics:
                self._metrics[key] = np.full(self.n_episodes, np.nan)
            self._metrics[key][index[keep]] = numbers[keep]

    def _store_table(self, index: np.ndarray, rows: list[Any]) -> bool:
        """:meth:`end_episodes`'s common case at the cost of one array conversion: every row is a mapping with the
        keys of the first, in any order, and every value a real number (no None). Returns False (nothing stored)
        otherwise, and the general path stores the rows."""
        keys = list(rows[0])
        if not all(isinstance(row, dict) and len(row) == len(keys) for row in rows):
            return False
        get = operator.itemgetter(*keys)  # (one key: the value itself, not a tuple)
        try:
            table = np.array([get(row) for row in rows])
        except (KeyError, TypeError, ValueError):  # a row lacks a key of the first, or ragged / odd values
            return False
        if table.dtype.kind not in "biuf" or table.size != len(rows) * len(keys) or table.ndim != min(len(keys), 2):
            return False
        table = table.astype(np.float64, copy=False).reshape(len(rows), len(keys))
        for column, key in enumerate(keys):
            if key not in self._metrics:
                self._metrics[key] = np.full(self.n_episodes, np.nan)
            self._metrics[key][index] = table[:, column]
        return True

    def returns(self) -> np.ndarray:
        return self._returns.reshape(-1, self.group_size)

    def lengths(self) -> np.ndarray:
        return self._lengths

    def metrics(self) -> dict[str, np.ndarray]:
        return {key: value.reshape(-1, self.group_size) for key, value in self._metrics.items()}

    def components(self) -> dict[str, np.ndarray]:
        return {key: value.reshape(-1, self.group_size) for key, value in self._components.items()}


def _nanmeans(arrays: dict[str, np.ndarray]) -> dict[str, float]:
    """``float(np.nanmean(value))`` of each array with a finite entry, all arrays (of one shape) in one reduction: the
    same zero-filled sum over each array, divided by its count of numbers."""
    if len({value.size for value in arrays.values()}) != 1:
        return {key: float(np.nanmean(value)) for key, value in arrays.items() if np.any(np.isfinite(value))}
    table = np.stack([np.asarray(value, dtype=np.float64).reshape(-1) for value in arrays.values()])
    missing = np.isnan(table)
    finite = np.isfinite(table).any(axis=1)
    table[missing] = 0.0
    with np.errstate(invalid="ignore", divide="ignore"):  # (a key without numbers is left out)
        means = np.sum(table, axis=1) / np.sum(~missing, axis=1, dtype=np.intp)
    return {key: float(mean) for key, mean, keep in zip(arrays, means, finite, strict=True) if keep}


def _takes_noise(policy_class: Any) -> bool:
    """Whether the policy class is a RunWalkPolicy (whose ``noise`` keyword GRPO records in ``policy_kwargs``)."""
    return isinstance(policy_class, type) and issubclass(policy_class, RunWalkPolicy)


__all__ = [
    "FOREIGN_NAMES",
    "GRPO",
    "KL_ESTIMATORS",
    "LOSS_TYPES",
    "MAX_LOG_RATIO",
    "TimestepsProgressBar",
    "importance_log_ratio",
    "query_seeds_key",
]
