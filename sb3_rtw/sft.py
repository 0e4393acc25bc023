"""Behaviour cloning (supervised fine-tuning) into a GRPO model.

The Run stage of Run-then-Walk starts from an imitation checkpoint: the planner is first trained to
reproduce expert (human) plans, then GRPO fine-tunes it with the planning rewards. This module is
planner-agnostic: it only calls :meth:`sb3_rtw.policies.PlannerPolicy.sft_loss` (cross-entropy on tokens for
the token planner, the denoising loss for diffusion); for a Gaussian head (``RunWalkPolicy``) it fits the mean by
a regression with per-entry scales set in closed form (see :func:`behaviour_cloning`).

It knows nothing of driving: demonstrations come from any env whose ``reset`` info holds the expert
action under ``expert_key`` (rtw_drive puts the human plan under ``"human_plan"``).
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Iterable, Mapping
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecEnv

from sb3_rtw.policies.base import PlannerPolicy

Observations = np.ndarray | dict[str, np.ndarray]

#: the held-out quantities that can select the kept SFT weights
SFT_MONITORS = ("val_l2", "val_loss")
#: the learning-rate schedules of behaviour cloning
SFT_LR_SCHEDULES = ("cosine", "constant", "decay")
#: with ``lr_schedule="decay"``: the share of the steps at the full learning rate before the cosine decay
DECAY_START = 0.7


def _n_samples(observations: Observations) -> int:
    if isinstance(observations, Mapping):
        lengths = {len(v) for v in observations.values()}
        if len(lengths) != 1:
            raise ValueError(f"observations: every key of a Dict observation needs the same length, got {sorted(lengths)}")
        return lengths.pop()
    return len(observations)


def _index(observations: Observations, idx: np.ndarray) -> Observations:
    if isinstance(observations, Mapping):
        return {k: v[idx] for k, v in observations.items()}
    return observations[idx]


def _to_tensor(observations: Observations, device: th.device) -> th.Tensor | dict[str, th.Tensor]:
    if isinstance(observations, Mapping):
        return {k: th.as_tensor(np.asarray(v), device=device) for k, v in observations.items()}
    return th.as_tensor(np.asarray(observations), device=device)


def _stack_obs(obs_list: list[Any]) -> Observations:
    if isinstance(obs_list[0], Mapping):
        return {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
    return np.stack(obs_list)


def collect_demonstrations(
    env: gym.Env | VecEnv,
    seeds: Iterable[int],
    expert_key: str = "human_plan",
    progress_bar: bool = False,
) -> tuple[Observations, np.ndarray]:
    """Collect (observation, expert action) pairs by resetting ``env`` with each seed.

    The expert action is read from the reset info (``info[expert_key]``), so the env is never stepped.

    :param env: a gymnasium env, or an SB3 VecEnv (its sub-envs are reset in chunks of ``num_envs``
        seeds and the expert actions read from ``reset_infos``)
    :param seeds: the reset seeds, e.g. ``env.query_seeds`` or ``rtw_drive.suite_seeds("train")``
    :param expert_key: key of the expert action in the reset info
    :param progress_bar: show a tqdm progress bar
    :return: ``(observations, actions)``: observations stacked along the first axis (a dict of arrays
        for Dict observation spaces) and actions of shape ``(n, *action_space.shape)``
    """
    from tqdm.auto import tqdm

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds: need at least one seed")
    observations: list[Any] = []
    actions: list[np.ndarray] = []
    bar = tqdm(total=len(seeds), desc="demonstrations", unit="scene", disable=not progress_bar)

    def expert(info: Mapping[str, Any]) -> np.ndarray:
        if expert_key not in info:
            raise KeyError(f"reset info has no expert action {expert_key!r} (keys: {sorted(info)}); pass expert_key=...")
        return np.asarray(info[expert_key], dtype=np.float32)

    if isinstance(env, VecEnv):
        n = env.num_envs
        for start in range(0, len(seeds), n):
            chunk = seeds[start : start + n]
            # pad the last chunk with its first seed; the padded entries are dropped below
            env._seeds = chunk + [chunk[0]] * (n - len(chunk))  # type: ignore[attr-defined]
            obs = env.reset()
            infos = env.reset_infos  # type: ignore[attr-defined]
            for i in range(len(chunk)):
                observations.append({k: v[i] for k, v in obs.items()} if isinstance(obs, dict) else obs[i])
                actions.append(expert(infos[i]))
            bar.update(len(chunk))
    else:
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            observations.append(obs)
            actions.append(expert(info))
            bar.update(1)
    bar.close()
    return _stack_obs(observations), np.stack(actions)


def behaviour_cloning(
    model: BaseAlgorithm,
    observations: Observations,
    actions: np.ndarray,
    epochs: int = 20,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    progress_bar: bool = True,
    validation: tuple[Observations, np.ndarray] | None = None,
    max_grad_norm: float | None = 1.0,
    seed: int | None = None,
    logger: Logger | None = None,
    reanchor: bool = True,
    l2_dims: int | None = None,
    fit_log_std: bool = True,
    lr_schedule: str = "decay",
    early_stopping: int | None = None,
    monitor: str = "val_l2",
    min_delta: float = 0.0,
    restore_best: bool = True,
) -> dict[str, Any]:
    """Behaviour cloning of expert actions into ``model.policy`` (a :class:`PlannerPolicy`).

    Minimises ``model.policy.sft_loss(obs, actions)`` with Adam over shuffled minibatches, the learning rate
    decaying to 0 over the last 30 % of the steps by default. The policy's own optimizer (the one GRPO uses) is left
    untouched, so that GRPO starts with fresh moments. Afterwards the model's KL reference is re-anchored on the cloned policy
    (``reanchor=True``), so that the Run stage is regularised towards the SFT checkpoint, as in the paper.

    **Gaussian heads** (a :class:`~sb3_rtw.policies.RunWalkPolicy` on a ``Box``, ``fit_log_std=True``): the mean
    is fitted by a heteroscedastic regression, the Gaussian negative log-likelihood of the raw targets with one
    scale per entry of the action that is set in closed form (the targets' spread before the first epoch, the
    RMS residual of the current mean after every epoch) rather than learned by gradient steps. Every entry of a
    plan is then fitted relative to its own residual: the heading of the first poses (spread 0.01 rad on
    rtw_drive, about 0.3 % of the ``[-pi, pi]`` box) as closely as the positions. With one shared scale the
    first headings came out off by 0.02 to 0.07 rad depending on the seed and even on the torch thread count,
    and the LQR tracker, which follows headings, then left the road (navtest PDMS 84.3 with one thread, 56.7
    with two, same seed). The noise scale ``log_std`` is set at the end, in closed form, to its
    maximum-likelihood value in the noise's own coordinates (:meth:`~sb3_rtw.policies.RunWalkPolicy.whiten`):
    gradient steps move it by about ``learning_rate`` per step, far too slowly to reach it within an SFT
    budget, and the SFT policy's spread is what GRPO explores with.

    **Held-out selection.** With ``validation``, the held-out loss and L2 error are measured after every epoch;
    ``restore_best=True`` (default) ends with the weights of the epoch with the best ``monitor`` value rather
    than those of the last epoch, and ``early_stopping=k`` stops once ``monitor`` has not improved by more than
    ``min_delta`` for ``k`` epochs.

    :param model: a GRPO model (any SB3 model whose policy is a :class:`PlannerPolicy`)
    :param observations: observations, first axis = samples (a dict of arrays for Dict spaces)
    :param actions: expert actions ``(n, *action_space.shape)`` in the env's action units
    :param epochs: passes over the data (the most, with ``early_stopping``)
    :param batch_size: minibatch size
    :param learning_rate: Adam learning rate (before the decay of ``lr_schedule``)
    :param progress_bar: show a tqdm progress bar over epochs with the current losses
    :param validation: optional held-out ``(observations, actions)``; its loss and the L2 error of the
        deterministic plan are recorded after every epoch
    :param max_grad_norm: gradient clipping (None: no clipping)
    :param seed: seed of the minibatch shuffling (None: the model's seed)
    :param logger: optional SB3 logger; ``sft/loss``, ``sft/val_loss``, ``sft/val_l2`` are recorded
        and dumped once per epoch (step = epoch)
    :param reanchor: call ``model.reanchor_reference()`` when done, if the model has it
    :param l2_dims: how many leading entries of the action's last axis the validation L2 error uses
        (2 for ``(x, y, heading)`` plans: the error in metres); None uses the whole last axis
    :param fit_log_std: for a Gaussian head with a state-independent ``log_std`` parameter, the closed-form
        regression scales and noise scale described above (``log_std`` is then not trained by gradient); False
        minimises the policy's own ``sft_loss`` and trains ``log_std`` by gradient like every other weight
    :param lr_schedule: ``"decay"`` (default: ``learning_rate`` for the first 70 % of the minibatch steps of
        ``epochs``, then a cosine down to 0), ``"cosine"`` (a cosine from the first step) or ``"constant"``. The
        decay averages out the noise of the last minibatches, which otherwise decides where the weights end; a
        cosine over the whole run under-trains the diffusion head at the demo's budget (``benchmarks/bench_sft.py``,
        docs/planners.md)
    :param early_stopping: stop after this many epochs without improvement of ``monitor`` (None: run all
        ``epochs``); needs ``validation``
    :param monitor: the held-out quantity that selects the kept weights: ``"val_l2"`` (the L2 error of the
        deterministic plan) or ``"val_loss"`` (the held-out value of the training loss; for a Gaussian head
        with ``fit_log_std``, under the regression scales of that epoch)
    :param min_delta: the smallest decrease of ``monitor`` that counts as an improvement
    :param restore_best: with ``validation``, end with the weights of the best epoch by ``monitor``
    :return: history with ``loss`` (mean train loss per epoch), ``epochs_run`` and, with ``validation``,
        ``val_loss`` and ``val_l2`` per epoch (the Euclidean error of the deterministic action over the last
        axis, averaged over the other axes and the samples) and ``best_epoch`` (1-based, by ``monitor``); with
        ``fit_log_std`` on a Gaussian head, ``log_std`` (its final values)
    """
    from tqdm.auto import tqdm

    policy = model.policy
    _check_arguments(policy, epochs, batch_size, learning_rate, lr_schedule, monitor, early_stopping, validation, min_delta)
    n = _n_samples(observations)
    actions = _checked_actions(policy, actions, n)
    rng = np.random.default_rng(model.seed if seed is None else seed)
    big_batch = max(batch_size, 1024)
    closed_form_std = fit_log_std and _has_free_log_std(policy)
    loss_fn = None
    if closed_form_std:
        # the per-entry scales of the regression: the targets' spread at first, the residuals' after each epoch
        scale = _residual_scale(policy, observations, actions, batch_size=big_batch, around_mean=False)
        loss_fn = partial(_regression_loss, scale=scale)
    trained = [p for name, p in policy.named_parameters() if not (closed_form_std and name == "log_std")]
    optimizer = th.optim.Adam(trained, lr=learning_rate)
    scheduler = None
    if lr_schedule != "constant":  # per minibatch step, down to 0 at the last step of `epochs`
        total_steps = epochs * math.ceil(n / batch_size)
        scheduler = th.optim.lr_scheduler.LambdaLR(optimizer, partial(_lr_factor, lr_schedule, total_steps))
    history: dict[str, Any] = {"loss": []}
    if validation is not None:
        history["val_loss"], history["val_l2"] = [], []
    best = _Best(monitor, min_delta, keep_state=restore_best)

    bar = tqdm(range(epochs), desc="SFT", unit="epoch", disable=not progress_bar)
    for epoch in bar:
        policy.set_training_mode(True)
        step = partial(_sft_step, policy, optimizer, scheduler, trained, max_grad_norm, loss_fn, epoch)
        history["loss"].append(_sft_epoch(step, observations, actions, rng.permutation(n), batch_size, policy.device))
        if loss_fn is not None:
            scale.copy_(_residual_scale(policy, observations, actions, batch_size=big_batch))
        postfix = {"loss": f"{history['loss'][-1]:.4f}"}
        if validation is not None:
            val_loss, val_l2 = _validate(policy, *validation, batch_size=big_batch, l2_dims=l2_dims, loss_fn=loss_fn)
            history["val_loss"].append(val_loss)
            history["val_l2"].append(val_l2)
            best.update(epoch + 1, history[monitor][-1], policy)
            postfix.update(val_loss=f"{val_loss:.4f}", val_l2=f"{val_l2:.3f}", best=str(best.epoch))
        bar.set_postfix(postfix)
        if logger is not None:
            for key in ("loss", "val_loss", "val_l2"):
                if key in history:
                    logger.record(f"sft/{key}", history[key][-1])
            logger.dump(step=epoch + 1)
        if validation is not None and early_stopping is not None and epoch + 1 - best.epoch >= early_stopping:
            break
    bar.close()
    history["epochs_run"] = len(history["loss"])
    if validation is not None:
        history["best_epoch"] = best.epoch
        if best.state is not None:
            policy.load_state_dict(best.state)
    policy.set_training_mode(False)
    if closed_form_std:
        history["log_std"] = fit_noise_scale(policy, observations, actions, batch_size=big_batch)
    if reanchor and hasattr(model, "reanchor_reference"):
        model.reanchor_reference()
    return history


def _check_arguments(
    policy: Any,
    epochs: int,
    batch_size: int,
    learning_rate: float,
    lr_schedule: str,
    monitor: str,
    early_stopping: int | None,
    validation: Any,
    min_delta: float,
) -> None:
    """The argument checks of :func:`behaviour_cloning` (a ``ValueError`` naming the parameter)."""
    if not isinstance(policy, PlannerPolicy):
        raise TypeError(f"behaviour_cloning needs a PlannerPolicy (sample / sft_loss), got {type(policy).__name__}")
    if epochs < 1:
        raise ValueError(f"epochs must be >= 1, got {epochs}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if learning_rate <= 0:
        raise ValueError(f"learning_rate must be > 0, got {learning_rate}")
    if lr_schedule not in SFT_LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {SFT_LR_SCHEDULES}, got {lr_schedule!r}")
    if monitor not in SFT_MONITORS:
        raise ValueError(f"monitor must be one of {SFT_MONITORS}, got {monitor!r}")
    if early_stopping is not None:
        if isinstance(early_stopping, bool) or not isinstance(early_stopping, (int, np.integer)) or early_stopping < 1:
            raise ValueError(f"early_stopping must be None or a positive integer (epochs of patience), got {early_stopping!r}")
        if validation is None:
            raise ValueError("early_stopping needs validation=(observations, actions) held out from the training data")
    if not (isinstance(min_delta, (int, float)) and min_delta >= 0):
        raise ValueError(f"min_delta must be a number >= 0, got {min_delta!r}")


def _checked_actions(policy: Any, actions: np.ndarray, n: int) -> np.ndarray:
    """``actions`` as float32 of the action space's shape, clipped into it (with a warning when it had to be)."""
    actions = np.asarray(actions, dtype=np.float32)
    if len(actions) != n:
        raise ValueError(f"actions: expected {n} actions (one per observation), got {len(actions)}")
    space_shape = getattr(policy.action_space, "shape", None)
    if space_shape and tuple(actions.shape[1:]) != tuple(space_shape):
        raise ValueError(f"actions: expected shape (n, {', '.join(map(str, space_shape))}), got {actions.shape}")
    low, high = getattr(policy.action_space, "low", None), getattr(policy.action_space, "high", None)
    if low is not None and np.any((actions < low) | (actions > high)):
        share = float(np.mean(np.any(((actions < low) | (actions > high)).reshape(n, -1), axis=1)))
        warnings.warn(f"{share:.1%} of the expert actions lie outside the action space; they are clipped to it")
        actions = np.clip(actions, low, high)
    return actions


def _lr_factor(kind: str, total_steps: int, step: int) -> float:
    """The learning-rate factor at minibatch ``step``: a cosine from 1 to 0 over all steps (``"cosine"``) or over
    the steps after :data:`DECAY_START` of them (``"decay"``, constant before)."""
    progress = min(1.0, step / max(1, total_steps))
    if kind == "decay":
        progress = max(0.0, (progress - DECAY_START) / (1.0 - DECAY_START))
    return 0.5 * (1.0 + math.cos(math.pi * progress))


class _Best:
    """The best epoch by a held-out quantity (lower is better) and, with ``keep_state``, the policy's weights then."""

    def __init__(self, monitor: str, min_delta: float, keep_state: bool) -> None:
        self.monitor, self.min_delta, self.keep_state = monitor, min_delta, keep_state
        self.value, self.epoch, self.state = math.inf, 0, None

    def update(self, epoch: int, value: float, policy: Any) -> None:
        if self.epoch == 0 or value < self.value - self.min_delta:
            self.value, self.epoch = value, epoch
            if self.keep_state:
                self.state = copy.deepcopy(policy.state_dict())


def _sft_step(
    policy: Any,
    optimizer: th.optim.Optimizer,
    scheduler: Any,
    trained: list[th.nn.Parameter],
    max_grad_norm: float | None,
    loss_fn: Any,
    epoch: int,
    obs: Any,
    actions: th.Tensor,
) -> float:
    """One optimizer step on a minibatch; returns its loss."""
    loss = policy.sft_loss(obs, actions) if loss_fn is None else loss_fn(policy, obs, actions)
    if not th.isfinite(loss):
        raise RuntimeError(f"SFT loss became {loss.item()} at epoch {epoch}; lower learning_rate")
    optimizer.zero_grad()
    loss.backward()
    if max_grad_norm is not None:
        th.nn.utils.clip_grad_norm_(trained, max_grad_norm)
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    return loss.item()


def _sft_epoch(
    step: Any, observations: Observations, actions: np.ndarray, order: np.ndarray, batch_size: int, device: Any
) -> float:
    """One pass over the data in the given order; returns the mean minibatch loss (weighted by size)."""
    losses, weights = [], []
    for start in range(0, len(order), batch_size):
        idx = order[start : start + batch_size]
        losses.append(step(_to_tensor(_index(observations, idx), device), th.as_tensor(actions[idx], device=device)))
        weights.append(len(idx))
    return float(np.average(losses, weights=weights))


@th.no_grad()
def _validate(
    policy: PlannerPolicy,
    observations: Observations,
    actions: np.ndarray,
    batch_size: int,
    l2_dims: int | None = None,
    loss_fn: Any = None,
) -> tuple[float, float]:
    """Mean SFT loss and mean L2 error (last axis) of the deterministic action on held-out data."""
    policy.set_training_mode(False)
    n = _n_samples(observations)
    actions = np.asarray(actions, dtype=np.float32)
    loss_sum, l2_sum = 0.0, 0.0
    for start in range(0, n, batch_size):
        idx = np.arange(start, min(n, start + batch_size))
        obs_t = _to_tensor(_index(observations, idx), policy.device)
        act_t = th.as_tensor(actions[idx], device=policy.device)
        loss = policy.sft_loss(obs_t, act_t) if loss_fn is None else loss_fn(policy, obs_t, act_t)
        loss_sum += loss.item() * len(idx)
        _, pred, _ = policy.sample(obs_t, deterministic=True)
        err = (pred.reshape(act_t.shape).float() - act_t).reshape(len(idx), -1, act_t.shape[-1] if act_t.ndim > 1 else 1)
        if l2_dims is not None:
            err = err[..., :l2_dims]
        l2_sum += th.linalg.norm(err, dim=-1).mean(dim=1).sum().item()
    return loss_sum / n, l2_sum / n


def _has_free_log_std(policy: PlannerPolicy) -> bool:
    log_std = getattr(policy, "log_std", None)
    return (
        isinstance(log_std, th.nn.Parameter)
        and bool(getattr(policy, "is_continuous", False))
        and hasattr(policy, "raw_mean")
        and hasattr(policy, "action_to_raw")
    )


def _regression_loss(policy: Any, obs: Any, actions: th.Tensor, scale: th.Tensor) -> th.Tensor:
    """Gaussian NLL of the raw targets around the policy's raw mean, with fixed per-entry scales ``scale``."""
    target = policy.action_to_raw(actions).reshape(actions.shape[0], -1).float()
    mean = policy.raw_mean(obs).reshape(actions.shape[0], -1)
    return -th.distributions.Normal(mean, scale, validate_args=False).log_prob(target).sum(dim=1).mean()


@th.no_grad()
def _residual_scale(
    policy: Any,
    observations: Observations,
    actions: np.ndarray,
    batch_size: int,
    around_mean: bool = True,
    whiten: bool = False,
) -> th.Tensor:
    """Per-entry RMS of ``raw_target - raw_mean(obs)`` (flattened; in the noise's white coordinates with
    ``whiten``), or with ``around_mean=False`` the standard deviation of the raw targets themselves."""
    n = _n_samples(observations)
    transform = policy.whiten if whiten and hasattr(policy, "whiten") else (lambda raw: raw.reshape(raw.shape[0], -1))
    total, sq_sum = None, None
    for start in range(0, n, batch_size):
        idx = np.arange(start, min(n, start + batch_size))
        values = policy.action_to_raw(th.as_tensor(actions[idx], device=policy.device)).float()
        if around_mean:
            values = values - policy.raw_mean(_to_tensor(_index(observations, idx), policy.device))
        values = transform(values)
        part, part_sum = (values**2).sum(dim=0), values.sum(dim=0)
        sq_sum = part if sq_sum is None else sq_sum + part
        total = part_sum if total is None else total + part_sum
    assert sq_sum is not None and total is not None
    var = sq_sum / n if around_mean else sq_sum / n - (total / n) ** 2
    return var.clamp_min(0.0).sqrt().clamp_min(1e-6)


@th.no_grad()
def fit_noise_scale(policy: Any, observations: Observations, actions: np.ndarray, batch_size: int = 1024) -> list[float]:
    """Set a Gaussian head's state-independent ``log_std`` to its maximum-likelihood value given the current mean.

    What :func:`behaviour_cloning` does at its end (``fit_log_std=True``); also useful on its own, e.g. to give
    a policy with a fitted mean another noise model (``RunWalkPolicy(noise=...)``) with the matching scale.

    For ``raw ~ N(mu(obs), Sigma)`` with ``Sigma`` diagonal in the noise's white coordinates
    (:meth:`~sb3_rtw.policies.RunWalkPolicy.whiten`; the raw coordinates themselves for independent noise),
    the NLL is minimised in each white coordinate's standard deviation by the RMS of
    ``whiten(raw_target - mu(obs))``.

    :param policy: a :class:`~sb3_rtw.policies.RunWalkPolicy` with a ``Box`` head
    :param observations: observations of the demonstrations
    :param actions: their expert actions, in env units
    :param batch_size: observations per forward pass
    :return: the new ``log_std`` values (flattened)
    """
    if not _has_free_log_std(policy):
        raise TypeError(
            f"fit_noise_scale needs a Gaussian head with a free log_std (RunWalkPolicy on a Box), got {type(policy).__name__}"
        )
    actions = np.asarray(actions, dtype=np.float32)
    std = _residual_scale(policy, observations, actions, batch_size, whiten=True)
    policy.log_std.data.copy_(std.log().reshape(policy.log_std.shape))
    return [float(v) for v in policy.log_std.detach().cpu().reshape(-1)]
