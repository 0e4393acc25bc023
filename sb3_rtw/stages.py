"""The stages of a training schedule: :class:`Stage`, :class:`Plateau`, :class:`StageLRSchedule`.

A schedule is a list of stages, each with its own reward, length, learning rate, KL weight and KL reference
(:mod:`sb3_rtw.recipes` builds the paper's); :class:`~sb3_rtw.schedule.StageScheduleCallback` runs it on a GRPO
model. :func:`schedule_timesteps` gives the env steps a schedule takes, for ``learn(total_timesteps=...)``.

The names here are also importable from :mod:`sb3_rtw.schedule`, where they lived before (models saved with a
stage learning-rate schedule pickle ``sb3_rtw.schedule.StageLRSchedule``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_rtw.grpo_params import IMPORTANCE_SAMPLING_LEVELS, check_dynamic_sampling, check_multi_objective, check_ref_sync
from sb3_rtw.policies.base import resolve_optimizer_class
from sb3_rtw.rewards import MultiReward, RewardFn, make_reward, reward_gate_terms

STAGE_LR_SCHEDULES = ("constant", "cosine")
#: a stage measured in epochs is complete once its elapsed epochs reach ``epochs - EPOCH_TOLERANCE``
#: (the stage schedule's test and :func:`stage_updates` share it, so that budgets and stage ends agree)
EPOCH_TOLERANCE = 1e-9
#: the GRPO settings a :class:`Stage` may set for its duration (None in the stage: the model's own); the schedule
#: puts the model's own values back in a stage that leaves them None
STAGE_MODEL_OPTIONS = (
    "dynamic_sampling",
    "dynamic_sampling_std",
    "max_resample_rollouts",
    "importance_sampling_level",
    "reward_weights",
    "multi_objective_aggregation",
    "sync_ref_model",
    "ref_model_sync_steps",
    "ref_model_mixup_alpha",
)


def _check_positive(name: str, value: Any, integer: bool = False) -> None:
    if value is None:
        return
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and value > 0 and (not integer or float(value).is_integer())
    if not ok:
        kind = "a positive integer" if integer else "a positive number"
        raise ValueError(f"{name} must be {kind} or None, got {value!r}")


@dataclass
class Stage:
    """One stage of a training schedule.

    :param name: the stage's name (also the name of its checkpoint ``<name>_end.zip``)
    :param reward: the stage reward: a registered name (``"run"``, ``"walk"``, ``"mixed"``, a preset such as
        ``"walk_released"``, or one added with :func:`sb3_rtw.rewards.register_reward`), ``"key:<name>"`` (the
        value of a key of the env's ``info["metrics"]``), a callable of a metrics mapping (docs/scoring.md
        section 8) returning a float, or several of these as a list or a name -> reward mapping (the reward is
        then their weighted sum, each reported in ``info["reward_components"]``)
    :param epochs: length in passes over the env's query seeds (may be fractional)
    :param timesteps: length in env steps; with both, the stage ends at whichever comes first
    :param learning_rate: the stage's learning rate (None: the model's own schedule)
    :param lr_schedule: ``"constant"`` or ``"cosine"`` (decay from ``learning_rate`` to 0 over the stage)
    :param beta: the stage's KL weight (None: the model's own)
    :param reanchor: copy the current policy into the KL reference when this stage starts (never for the first
        stage of a schedule, whose reference is the starting checkpoint)
    :param reward_kwargs: keyword arguments of a named reward (e.g. ``{"delta": 5.0}`` for ``"walk"``)
    :param reset_optimizer: give the policy a fresh optimizer when this stage starts (no moments, step 0:
        ``model.reset_optimizer()``), as the paper's release does when it starts Walk from the merged Run
        checkpoint as a new training run. Implied by ``optimizer_class`` or ``optimizer_kwargs``
    :param optimizer_class: the optimizer from this stage on, a class or a name (``"adamw"``,
        :func:`sb3_rtw.policies.resolve_optimizer_class`); None keeps the policy's
    :param optimizer_kwargs: its keyword arguments without the learning rate (e.g. ``{"weight_decay": 0.01}``);
        None keeps the policy's
    :param reward_weights: with several rewards, their weights (a list in order or a mapping by name; None: 1.0
        each); also GRPO's ``reward_weights`` during the stage
    :param multi_objective_aggregation: GRPO's ``multi_objective_aggregation`` during the stage (None: the model's)
    :param dynamic_sampling: GRPO's ``dynamic_sampling`` during the stage: ``"filter"``, ``"resample"``, ``"off"``
        (none in this stage) or None (the model's)
    :param dynamic_sampling_std: GRPO's ``dynamic_sampling_std`` during the stage (None: the model's)
    :param max_resample_rollouts: GRPO's ``max_resample_rollouts`` during the stage (None: the model's)
    :param importance_sampling_level: ``"token"`` or ``"sequence"`` (GSPO) during the stage (None: the model's)
    :param sync_ref_model: GRPO's ``sync_ref_model`` during the stage: move the KL reference towards the policy
        every ``ref_model_sync_steps`` optimizer steps (``reanchor`` moves it once, at the stage start)
    :param ref_model_sync_steps: GRPO's ``ref_model_sync_steps`` during the stage (None: the model's)
    :param ref_model_mixup_alpha: GRPO's ``ref_model_mixup_alpha`` during the stage (None: the model's)
    """

    name: str
    reward: str | RewardFn
    epochs: float | None = None
    timesteps: int | None = None
    learning_rate: float | None = None
    lr_schedule: str = "constant"
    beta: float | None = None
    reanchor: bool = True
    reward_kwargs: dict[str, Any] | None = None
    reset_optimizer: bool = False
    optimizer_class: Any = None
    optimizer_kwargs: dict[str, Any] | None = None
    reward_weights: Any = None
    multi_objective_aggregation: str | None = None
    dynamic_sampling: str | None = None
    dynamic_sampling_std: float | None = None
    max_resample_rollouts: int | None = None
    importance_sampling_level: str | None = None
    sync_ref_model: bool | None = None
    ref_model_sync_steps: int | None = None
    ref_model_mixup_alpha: float | None = None
    reward_fn: RewardFn = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or os.sep in self.name or self.name in (".", ".."):
            raise ValueError(f"Stage name must be a non-empty string usable as a file name, got {self.name!r}")
        if self.epochs is None and self.timesteps is None:
            raise ValueError(f"Stage {self.name!r} needs a length: give epochs (passes over the query seeds) or timesteps")
        _check_positive(f"Stage {self.name!r} epochs", self.epochs)
        _check_positive(f"Stage {self.name!r} timesteps", self.timesteps, integer=True)
        if self.timesteps is not None:
            self.timesteps = int(self.timesteps)
        _check_positive(f"Stage {self.name!r} learning_rate", self.learning_rate)
        if self.lr_schedule not in STAGE_LR_SCHEDULES:
            raise ValueError(f"Stage {self.name!r} lr_schedule must be one of {STAGE_LR_SCHEDULES}, got {self.lr_schedule!r}")
        if self.beta is not None and not (
            isinstance(self.beta, (int, float, np.number)) and math.isfinite(self.beta) and self.beta >= 0
        ):
            raise ValueError(f"Stage {self.name!r} beta must be a number >= 0 or None, got {self.beta!r}")
        if not isinstance(self.reanchor, bool):
            raise ValueError(f"Stage {self.name!r} reanchor must be True or False, got {self.reanchor!r}")
        if not isinstance(self.reset_optimizer, bool):
            raise ValueError(f"Stage {self.name!r} reset_optimizer must be True or False, got {self.reset_optimizer!r}")
        if self.optimizer_class is not None:
            try:
                resolve_optimizer_class(self.optimizer_class)
            except ValueError as error:
                raise ValueError(f"Stage {self.name!r} {error}") from None
        if self.optimizer_kwargs is not None and not isinstance(self.optimizer_kwargs, dict):
            raise ValueError(f"Stage {self.name!r} optimizer_kwargs must be a dict or None, got {self.optimizer_kwargs!r}")
        owner = f"Stage {self.name!r} "
        check_dynamic_sampling(
            None if self.dynamic_sampling == "off" else self.dynamic_sampling,
            self.dynamic_sampling_std,
            self.max_resample_rollouts,
            owner,
        )
        if self.importance_sampling_level is not None and self.importance_sampling_level not in IMPORTANCE_SAMPLING_LEVELS:
            raise ValueError(
                f"{owner}importance_sampling_level must be one of {IMPORTANCE_SAMPLING_LEVELS} or None, "
                f"got {self.importance_sampling_level!r}"
            )
        check_multi_objective(None, self.multi_objective_aggregation, owner)
        check_ref_sync(self.sync_ref_model, self.ref_model_sync_steps, self.ref_model_mixup_alpha, owner)
        several = isinstance(self.reward, (list, tuple, dict))
        if several:
            if self.reward_kwargs:
                raise ValueError(f"{owner}reward_kwargs apply to a reward given by name; bind them per reward of the list")
            try:
                self.reward_fn = MultiReward(self.reward, self.reward_weights)
            except ValueError as error:
                raise ValueError(f"{owner}{error}") from None
        else:
            if self.reward_weights is not None:
                raise ValueError(
                    f"{owner}reward_weights need several rewards (a list or a mapping), got reward={self.reward!r}"
                )
            self.reward_fn = make_reward(self.reward, **(self.reward_kwargs or {}))

    def model_options(self) -> dict[str, Any]:
        """The GRPO settings this stage sets (:data:`STAGE_MODEL_OPTIONS` it does not leave None)."""
        options = {name: getattr(self, name) for name in STAGE_MODEL_OPTIONS if getattr(self, name) is not None}
        if options.get("dynamic_sampling") == "off":
            options["dynamic_sampling"] = None
        if isinstance(self.reward_fn, MultiReward):
            options["reward_weights"] = dict(self.reward_fn.weights)
        return options

    @property
    def resets_optimizer(self) -> bool:
        """Whether the stage starts with a fresh optimizer (``reset_optimizer``, or another optimizer given)."""
        return self.reset_optimizer or self.optimizer_class is not None or self.optimizer_kwargs is not None

    @property
    def gate_terms(self) -> tuple[str, ...] | None:
        """The Walk gate of this stage's reward, or None for a reward without one (e.g. Run's PDMS)."""
        return reward_gate_terms(self.reward_fn)

    @property
    def is_walk(self) -> bool:
        """Whether the stage's reward is gated (Walk-style)."""
        return self.gate_terms is not None


@dataclass
class Plateau:
    """Switch to the next stage once a rollout metric has stopped improving.

    The metric's mean is taken per epoch of the stage; the stage ends when it has not improved by more than
    ``min_delta`` on the best epoch for ``patience`` epochs, not before ``min_epochs`` epochs and at the latest
    after ``max_epochs`` (or the stage's own length). The last stage of a schedule always runs its own length.

    :param metric: ``"rollout/<key>"`` for a metrics contract key (``"rollout/ep"``, ``"rollout/pdms"``...),
        read from ``model.last_group_metrics``, or ``"rollout/reward"`` for the stage reward
        (``model.last_group_rewards``)
    :param patience: epochs without improvement before switching
    :param min_delta: the smallest change that counts as an improvement
    :param min_epochs: the fewest epochs a stage lasts
    :param max_epochs: the most epochs a stage lasts (None: the stage's own length)
    :param mode: ``"max"`` (higher is better) or ``"min"``
    """

    metric: str = "rollout/ep"
    patience: int = 1
    min_delta: float = 0.0
    min_epochs: int = 1
    max_epochs: int | None = None
    mode: str = "max"

    def __post_init__(self) -> None:
        if not isinstance(self.metric, str) or not self.metric.startswith("rollout/") or self.metric == "rollout/":
            raise ValueError(f"Plateau metric must be 'rollout/<key>' (e.g. 'rollout/ep'), got {self.metric!r}")
        _check_positive("Plateau patience", self.patience, integer=True)
        _check_positive("Plateau min_epochs", self.min_epochs, integer=True)
        _check_positive("Plateau max_epochs", self.max_epochs, integer=True)
        if self.max_epochs is not None and self.max_epochs < self.min_epochs:
            raise ValueError(f"Plateau max_epochs ({self.max_epochs}) must be >= min_epochs ({self.min_epochs})")
        if not (isinstance(self.min_delta, (int, float, np.number)) and math.isfinite(self.min_delta) and self.min_delta >= 0):
            raise ValueError(f"Plateau min_delta must be a number >= 0, got {self.min_delta!r}")
        if self.mode not in ("max", "min"):
            raise ValueError(f"Plateau mode must be 'max' or 'min', got {self.mode!r}")

    @property
    def key(self) -> str:
        """The metric's key after ``rollout/``."""
        return self.metric.split("/", 1)[1]


class StageLRSchedule:
    """A stage-local learning-rate schedule (replaces ``model.lr_schedule`` during a stage).

    SB3 calls schedules with the progress remaining over the whole ``learn()`` call; a stage's schedule instead
    follows the stage's own progress, which the callback sets in :attr:`progress` (0 at the stage start, 1 at
    its end). ``"cosine"`` decays from ``learning_rate`` to 0.

    :param learning_rate: the stage's initial learning rate
    :param kind: ``"constant"`` or ``"cosine"``
    :param base: the model's own schedule, restored after the schedule
    """

    def __init__(self, learning_rate: float, kind: str, base: Any = None) -> None:
        if kind not in STAGE_LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {STAGE_LR_SCHEDULES}, got {kind!r}")
        self.learning_rate = float(learning_rate)
        self.kind = kind
        self.base = base
        self.progress = 0.0

    def __call__(self, progress_remaining: float) -> float:
        if self.kind == "constant":
            return self.learning_rate
        progress = min(max(self.progress, 0.0), 1.0)
        return self.learning_rate * 0.5 * (1.0 + math.cos(math.pi * progress))

    def __repr__(self) -> str:
        return f"StageLRSchedule({self.learning_rate}, {self.kind!r}, progress={self.progress:.3f})"


def stage_updates(epochs: float | None, timesteps: int | None, n_query_seeds: int, batch_size: int, rollout: int) -> int:
    """The GRPO updates a stage of ``epochs`` and / or ``timesteps`` lasts (whole updates, rounded up).

    :param epochs: the stage's length in passes over the query seeds (None: not measured in epochs)
    :param timesteps: the stage's length in env steps (None: not measured in timesteps)
    :param n_query_seeds: the number of query seeds of the env
    :param batch_size: GRPO's ``batch_size`` (queries per update)
    :param rollout: env steps per update (``batch_size * group_size * episode_length``)
    """
    updates = math.inf
    if timesteps is not None:
        updates = math.ceil(timesteps / rollout)
    if epochs is not None:
        updates = min(updates, math.ceil((epochs - EPOCH_TOLERANCE) / (batch_size / n_query_seeds)))
    if updates == math.inf:
        raise ValueError("a stage needs epochs or timesteps")
    return max(0, int(updates))


def schedule_timesteps(
    stages: Sequence[Stage],
    n_query_seeds: int,
    group_size: int,
    batch_size: int,
    episode_length: int = 1,
    switch: str | Plateau = "fixed",
) -> int:
    """The env steps a schedule takes with GRPO: pass it as ``learn(total_timesteps=...)``.

    This is the one place a budget is computed from epochs (the demo, ``sb3-rtw train``, the examples and the
    README use it). Stages switch between updates, so each stage lasts a whole number of updates of
    ``batch_size * group_size`` episodes (:func:`stage_updates`, rounding up): a stage measured in epochs lasts
    until ``epochs`` passes over the ``n_query_seeds`` query seeds are done, so ``epochs x n_query_seeds x
    group_size`` is too short whenever ``batch_size`` does not divide the stage's queries. Under a
    :class:`Plateau` a stage may end earlier; the count is then its longest length. Training stops by itself
    when the last stage ends, so a larger ``total_timesteps`` is harmless; a smaller one ends training in the
    middle of a stage (the callback warns).

    :param stages: the schedule
    :param n_query_seeds: the number of query seeds of the env (``len(env.query_seeds)``)
    :param group_size: GRPO's ``group_size``
    :param batch_size: GRPO's ``batch_size`` (queries per update)
    :param episode_length: env steps per episode (1 for one-step scoring envs such as rtw_drive's)
    :param switch: the callback's ``switch``
    """
    for name, value in (("n_query_seeds", n_query_seeds), ("group_size", group_size), ("batch_size", batch_size)):
        _check_positive(name, value, integer=True)
    _check_positive("episode_length", episode_length, integer=True)
    rollout = int(batch_size) * int(group_size) * int(episode_length)
    total = 0
    for i, stage in enumerate(stages):
        epochs = stage.epochs
        if isinstance(switch, Plateau) and i < len(stages) - 1 and switch.max_epochs is not None:
            epochs = switch.max_epochs if epochs is None else min(epochs, switch.max_epochs)
        total += stage_updates(epochs, stage.timesteps, int(n_query_seeds), int(batch_size), rollout) * rollout
    return total


__all__ = [
    "EPOCH_TOLERANCE",
    "STAGE_LR_SCHEDULES",
    "STAGE_MODEL_OPTIONS",
    "Plateau",
    "Stage",
    "StageLRSchedule",
    "schedule_timesteps",
    "stage_updates",
]
