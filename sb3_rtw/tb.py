"""TensorBoard callbacks for GRPO runs: sampled-plan images, periodic evaluation, hyperparameters.

GRPO itself logs ``rollout/<key>`` for every key of ``info["metrics"]`` and the schedule logs
``schedule/stage``; these callbacks add what a training loop cannot know by itself:

- :class:`GroupSpreadCallback`: how far apart the rewards of one group are (``rollout/group_reward_range``
  and a histogram of the within-group standard deviations): GRPO learns only from the spread inside a group;
- :class:`PlanImageCallback`: an image of sampled plans every N updates (``images/<key>``);
- :class:`PeriodicEvalCallback`: a user evaluation function every N timesteps, logged as ``eval/<key>``
  and kept in :attr:`PeriodicEvalCallback.history` (what the demo's stage-evolution figure plots);
- :class:`HParamsCallback` / :func:`log_hparams`: the run's hyperparameters with final metrics in
  TensorBoard's HPARAMS tab.

They know nothing of driving; the renderer of rtw_drive plans is
:func:`sb3_rtw.experiments.plotting.driving_plan_renderer`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import HParam, Image, Logger

#: log formats that cannot show images / hparams
_NOT_TEXT = ("stdout", "log", "json", "csv")


def _hparam_value(value: Any) -> bool | str | float | int:
    if isinstance(value, (bool, str, int, float)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def log_hparams(logger: Logger, hparams: Mapping[str, Any], metrics: Mapping[str, float], step: int = 0) -> None:
    """Write ``hparams`` with ``metrics`` to TensorBoard's HPARAMS tab (and the metrics as scalars).

    :param logger: an SB3 logger (``model.logger``)
    :param hparams: hyperparameters; values that are not bool / str / number are logged as ``str(value)``
    :param metrics: final metrics, e.g. ``{"eval/navtest_pdms": 83.1}``; each is also recorded as a scalar
        under the same key so that the HPARAMS tab can find it
    :param step: the TensorBoard step of the scalars
    """
    if not metrics:
        raise ValueError("metrics: need at least one final metric for TensorBoard's HPARAMS tab")
    clean = {k: _hparam_value(v) for k, v in hparams.items()}
    for key, value in metrics.items():
        logger.record(key, float(value))
    logger.record("hparams", HParam(clean, {k: float(v) for k, v in metrics.items()}), exclude=_NOT_TEXT)
    logger.dump(step=step)


class HParamsCallback(BaseCallback):
    """Log hyperparameters and final metrics (``metric_fn(model)``) to TensorBoard when training ends.

    :param hparams: hyperparameters to show; ``None`` logs the model's main constructor arguments
    :param metric_fn: called with the model at the end of training, returns the final metrics
        (e.g. a navtest evaluation: ``{"eval/navtest_pdms": ...}``)
    """

    #: model attributes logged when ``hparams`` is None
    DEFAULT_KEYS = (
        "learning_rate",
        "group_size",
        "batch_size",
        "n_epochs",
        "clip_range",
        "beta",
        "loss_type",
        "scale_rewards",
    )

    def __init__(
        self, metric_fn: Callable[[Any], Mapping[str, float]], hparams: Mapping[str, Any] | None = None, verbose: int = 0
    ):
        super().__init__(verbose)
        self.metric_fn = metric_fn
        self.hparams = hparams
        self.final_metrics: dict[str, float] = {}

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        hparams = dict(self.hparams) if self.hparams is not None else {}
        if self.hparams is None:
            for key in self.DEFAULT_KEYS:
                value = getattr(self.model, key, None)
                if value is not None:
                    hparams[key] = value if not callable(value) else "schedule"
            hparams["algo"] = type(self.model).__name__
            hparams["policy"] = type(self.model.policy).__name__
        self.final_metrics = {k: float(v) for k, v in self.metric_fn(self.model).items()}
        log_hparams(self.logger, hparams, self.final_metrics, step=self.num_timesteps)


class GroupSpreadCallback(BaseCallback):
    """Log the spread of rewards inside each GRPO group at every rollout end.

    GRPO learns only from the reward differences inside a group (a group whose samples all score the same
    gives zero advantages). Reads ``model.last_group_rewards`` (the episode returns of the last rollout,
    ``(batch_size, group_size)``) and logs ``rollout/group_reward_range`` (mean of max - min over groups),
    ``rollout/group_reward_range_max`` and a TensorBoard histogram ``rollout/group_reward_std_hist`` of
    the within-group standard deviations (GRPO itself logs their mean as ``rollout/reward_std``).
    """

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        rewards = getattr(self.model, "last_group_rewards", None)
        if rewards is None:
            return
        rewards = np.asarray(rewards, dtype=np.float64)
        if rewards.ndim != 2 or rewards.size == 0:
            return
        spread = rewards.max(axis=1) - rewards.min(axis=1)
        self.logger.record("rollout/group_reward_range", float(spread.mean()))
        self.logger.record("rollout/group_reward_range_max", float(spread.max()))
        self.logger.record("rollout/group_reward_std_hist", rewards.std(axis=1, ddof=1), exclude=_NOT_TEXT)


class PlanImageCallback(BaseCallback):
    """Every ``every_n_updates`` rollouts, log ``render_fn(model)`` as a TensorBoard image.

    :param render_fn: called with the model, returns an ``(H, W, 3)`` uint8 image (e.g. sampled plans
        drawn on a bird's-eye view, see :func:`sb3_rtw.experiments.plotting.driving_plan_renderer`)
    :param every_n_updates: rollouts (GRPO updates) between two images; the first one is logged at the first rollout
    :param key: the image is logged as ``images/<key>``
    """

    def __init__(
        self, render_fn: Callable[[Any], np.ndarray], every_n_updates: int = 10, key: str = "sampled_plans", verbose: int = 0
    ):
        super().__init__(verbose)
        if every_n_updates < 1:
            raise ValueError(f"every_n_updates must be >= 1, got {every_n_updates}")
        self.render_fn = render_fn
        self.every_n_updates = every_n_updates
        self.key = key
        self.n_rollouts = 0
        self.n_images = 0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if self.n_rollouts % self.every_n_updates == 0:
            image = np.asarray(self.render_fn(self.model))
            if image.ndim != 3 or image.shape[-1] not in (3, 4):
                raise ValueError(f"render_fn must return an (H, W, 3) image, got shape {image.shape}")
            self.logger.record(f"images/{self.key}", Image(image[..., :3], "HWC"), exclude=_NOT_TEXT)
            self.n_images += 1
        self.n_rollouts += 1


class PeriodicEvalCallback(BaseCallback):
    """Evaluate the model with ``eval_fn`` every ``eval_freq`` timesteps, at the start and at the end.

    :param eval_fn: called with the model, returns a flat mapping of metrics (e.g. navtest means x 100)
    :param eval_freq: timesteps between evaluations
    :param timesteps_per_epoch: if given, each record also holds ``epoch = timesteps / timesteps_per_epoch``
    :param stage_fn: optional, called with the model, returns the current stage name (kept in the record)

    :attr:`history` is a list of dicts ``{"timesteps", "epoch", "stage", **metrics}``; every metric is
    also logged as ``eval/<key>``.
    """

    def __init__(
        self,
        eval_fn: Callable[[Any], Mapping[str, float]],
        eval_freq: int,
        timesteps_per_epoch: int | None = None,
        stage_fn: Callable[[Any], str | None] | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if eval_freq < 1:
            raise ValueError(f"eval_freq must be >= 1, got {eval_freq}")
        self.eval_fn = eval_fn
        self.eval_freq = eval_freq
        self.timesteps_per_epoch = timesteps_per_epoch
        self.stage_fn = stage_fn
        self.history: list[dict[str, Any]] = []
        self._next = 0

    def evaluate(self) -> dict[str, Any]:
        metrics = {k: float(v) for k, v in self.eval_fn(self.model).items()}
        record: dict[str, Any] = {"timesteps": int(self.num_timesteps)}
        record["epoch"] = self.num_timesteps / self.timesteps_per_epoch if self.timesteps_per_epoch else None
        record["stage"] = self.stage_fn(self.model) if self.stage_fn is not None else None
        record.update(metrics)
        self.history.append(record)
        for key, value in metrics.items():
            self.logger.record(f"eval/{key}", value)
        if self.verbose:
            shown = ", ".join(f"{k}={v:.2f}" for k, v in metrics.items())
            print(f"[eval] timesteps={self.num_timesteps} stage={record['stage']}: {shown}", flush=True)
        return record

    def _on_training_start(self) -> None:
        self._next = self.num_timesteps + self.eval_freq
        if not self.history or self.history[-1]["timesteps"] != self.num_timesteps:
            self.evaluate()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        # evaluate between updates' rollouts, once the budget has passed the next mark
        if self.num_timesteps >= self._next:
            self.evaluate()
            while self._next <= self.num_timesteps:
                self._next += self.eval_freq

    def _on_training_end(self) -> None:
        if not self.history or self.history[-1]["timesteps"] != self.num_timesteps:
            self.evaluate()
