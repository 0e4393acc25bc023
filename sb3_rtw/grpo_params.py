"""GRPO's hyperparameter vocabulary and checks: the allowed values, TRL's and PPO's names for them, validation.

Kept apart from :mod:`sb3_rtw.grpo` so that the algorithm module reads as the algorithm. Every check raises a
``ValueError`` naming the parameter and the allowed values; keyword arguments GRPO does not take raise a
``TypeError`` naming GRPO's equivalent where TRL's ``GRPOConfig`` or SB3's ``PPO`` spell it differently.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_rtw.buffers import SCALE_REWARDS
from sb3_rtw.replay import REPLAY_MODES

LOSS_TYPES = ("grpo", "bnpo", "dr_grpo", "dapo")
KL_ESTIMATORS = ("k3", "exact")
#: ``dynamic_sampling``: None (train on every group), "filter" (drop the groups whose reward spread is at most
#: ``dynamic_sampling_std``), "resample" (also collect fresh queries until the batch has ``batch_size`` informative groups)
DYNAMIC_SAMPLING = (None, "filter", "resample")
#: ``importance_sampling_level``: one ratio per token (PPO / GRPO) or one per sample (GSPO)
IMPORTANCE_SAMPLING_LEVELS = ("token", "sequence")
#: ``multi_objective_aggregation``: sum the weighted rewards, then normalise in the group (GRPO), or normalise each
#: reward in its group, sum with weights and normalise the sum over the batch (GDPO)
MULTI_OBJECTIVE_AGGREGATIONS = ("sum_then_normalize", "normalize_then_sum")
#: TRL ``GRPOConfig`` and SB3 ``PPO`` keyword names that GRPO spells differently (or has no use for): the
#: constructor names GRPO's equivalent in its error instead of a bare "unexpected keyword" (docs/grpo.md has the table)
FOREIGN_NAMES: dict[str, str] = {
    "num_generations": "TRL's num_generations (completions per prompt) is GRPO's group_size",
    "epsilon": "TRL's epsilon (lower clip) is GRPO's clip_range",
    "epsilon_high": "TRL's epsilon_high (upper clip) is GRPO's clip_range_high",
    "num_iterations": "TRL's num_iterations (mu, passes per batch) is GRPO's n_epochs",
    "per_device_train_batch_size": "TRL's per_device_train_batch_size (completions per optimizer step) is GRPO's "
    "minibatch_size (env steps per optimizer step; one per episode on a one-step env)",
    "generation_batch_size": "TRL's generation_batch_size (completions per generation) is GRPO's batch_size * group_size "
    "(batch_size counts queries, i.e. prompts)",
    "steps_per_generation": "TRL's steps_per_generation (optimizer steps per generation) is set here through "
    "minibatch_size: batch_size * group_size / minibatch_size steps per pass, n_epochs passes",
    "temperature": "GRPO has no sampling temperature: the policy's own distribution is sampled (log_std_init sets the "
    "Gaussian's initial spread)",
    "n_steps": "PPO's n_steps * n_envs rollout is GRPO's batch_size * group_size episodes (batch_size counts queries, "
    "not minibatch steps)",
    "gamma": "GRPO has no discount: an episode's (undiscounted) return is compared within its group",
    "gae_lambda": "GRPO has no critic and no GAE: the advantage is the group-relative episode return",
    "vf_coef": "GRPO has no critic (no value loss)",
    "clip_range_vf": "GRPO has no critic (no value clipping)",
    "normalize_advantage": "PPO's normalize_advantage is GRPO's scale_rewards ('group', 'batch' or 'none')",
    "target_kl": "GRPO has no early stop on approx_kl; beta weights a KL penalty to the reference policy instead",
    "use_sde": "GRPO has no state-dependent exploration (use_sde)",
    "sde_sample_freq": "GRPO has no state-dependent exploration (sde_sample_freq)",
    "rollout_buffer_class": "GRPO uses its own group rollout buffer",
    "rollout_buffer_kwargs": "GRPO uses its own group rollout buffer",
    # verl / EasyR1 / DAPO spellings
    "filter_groups": "verl's algorithm.filter_groups (DAPO's dynamic sampling) is GRPO's dynamic_sampling "
    "('filter' or 'resample')",
    "max_num_gen_batches": "verl's filter_groups.max_num_gen_batches is GRPO's max_resample_rollouts "
    "(extra rollouts per update, with dynamic_sampling='resample')",
    "loss_agg_mode": "verl's loss_agg_mode is GRPO's loss_type: 'token-mean' is 'dapo', 'seq-mean-token-mean' is "
    "'grpo', 'seq-mean-token-sum-norm' is 'dr_grpo'",
    "clip_ratio_low": "verl's clip_ratio_low is GRPO's clip_range",
    "clip_ratio_high": "verl's clip_ratio_high is GRPO's clip_range_high",
    "ppo_epochs": "verl's ppo_epochs is GRPO's n_epochs",
    "rollout_n": "verl's rollout.n (samples per prompt) is GRPO's group_size",
    "loss_mode": "verl's policy_loss.loss_mode='gspo' is GRPO's importance_sampling_level='sequence'",
    "kl_coef": "verl's kl_loss_coef / EasyR1's kl_coef is GRPO's beta",
    "kl_loss_coef": "verl's kl_loss_coef / EasyR1's kl_coef is GRPO's beta",
    "ref_model_sync_freq": "GRPO (as TRL) spells it ref_model_sync_steps (optimizer steps between reference syncs)",
}


def unexpected_keywords(kwargs: dict[str, Any]) -> str:
    """The ``TypeError`` message for keyword arguments GRPO does not take, naming GRPO's equivalents."""
    lines = [f"GRPO got unexpected keyword argument(s) {sorted(kwargs)}"]
    for name in sorted(kwargs):
        if name in FOREIGN_NAMES:
            lines.append(f"{name}: {FOREIGN_NAMES[name]}")
    if len(lines) > 1:
        lines.append("see the table of PPO / TRL names in docs/grpo.md")
    return "; ".join(lines)


def check_params(**params: Any) -> None:
    """Validate GRPO's hyperparameters: a ValueError naming the parameter and the allowed values."""

    def is_schedule(value: Any) -> bool:
        return callable(value)

    if not isinstance(params["group_size"], (int, np.integer)) or params["group_size"] < 2:
        raise ValueError(
            f"group_size must be an integer >= 2 (GRPO compares samples within a group), got {params['group_size']!r}"
        )
    if not isinstance(params["batch_size"], (int, np.integer)) or params["batch_size"] < 1:
        raise ValueError(f"batch_size must be an integer >= 1 (queries per update), got {params['batch_size']!r}")
    if not isinstance(params["n_epochs"], (int, np.integer)) or params["n_epochs"] < 1:
        raise ValueError(f"n_epochs must be an integer >= 1, got {params['n_epochs']!r}")
    mb = params["minibatch_size"]
    if mb is not None and (not isinstance(mb, (int, np.integer)) or mb < 1):
        raise ValueError(f"minibatch_size must be None (whole batch) or an integer >= 1, got {mb!r}")
    for name in ("clip_range", "clip_range_high"):
        value = params[name]
        if value is None and name == "clip_range_high":
            continue
        if not is_schedule(value) and (not isinstance(value, (int, float)) or not value > 0):
            raise ValueError(f"{name} must be a float > 0 or a schedule, got {value!r}")
    if not isinstance(params["beta"], (int, float)) or params["beta"] < 0:
        raise ValueError(f"beta must be a float >= 0 (0 keeps no reference policy), got {params['beta']!r}")
    if params["loss_type"] not in LOSS_TYPES:
        hint = ""
        if params["loss_type"] in ("cispo", "sapo", "luspo"):
            hint = " (see the loss table in docs/grpo.md)"
        raise ValueError(f"loss_type must be one of {LOSS_TYPES}, got {params['loss_type']!r}{hint}")
    if params["scale_rewards"] not in SCALE_REWARDS:
        raise ValueError(f"scale_rewards must be one of {SCALE_REWARDS}, got {params['scale_rewards']!r}")
    if not isinstance(params["advantage_eps"], (int, float)) or params["advantage_eps"] < 0:
        raise ValueError(f"advantage_eps must be a float >= 0, got {params['advantage_eps']!r}")
    mgn = params["max_grad_norm"]
    if mgn is not None and (not isinstance(mgn, (int, float)) or not mgn > 0):
        raise ValueError(f"max_grad_norm must be None or a float > 0, got {mgn!r}")
    if params["kl_estimator"] not in KL_ESTIMATORS:
        raise ValueError(f"kl_estimator must be one of {KL_ESTIMATORS}, got {params['kl_estimator']!r}")
    if not isinstance(params["ent_coef"], (int, float)) or params["ent_coef"] < 0:
        raise ValueError(f"ent_coef must be a float >= 0, got {params['ent_coef']!r}")
    if params["replay"] not in REPLAY_MODES:
        raise ValueError(f"replay must be one of {REPLAY_MODES}, got {params['replay']!r}")
    check_dynamic_sampling(params["dynamic_sampling"], params["dynamic_sampling_std"], params["max_resample_rollouts"])
    if params["importance_sampling_level"] not in IMPORTANCE_SAMPLING_LEVELS:
        level = params["importance_sampling_level"]
        raise ValueError(f"importance_sampling_level must be one of {IMPORTANCE_SAMPLING_LEVELS}, got {level!r}")
    check_multi_objective(params["reward_weights"], params["multi_objective_aggregation"])
    check_ref_sync(params["sync_ref_model"], params["ref_model_sync_steps"], params["ref_model_mixup_alpha"])


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) and math.isfinite(value)


def check_dynamic_sampling(mode: Any, std: Any, max_resample_rollouts: Any, owner: str = "") -> None:
    """Validate ``dynamic_sampling``, ``dynamic_sampling_std`` and ``max_resample_rollouts``."""
    if mode not in DYNAMIC_SAMPLING:
        raise ValueError(f"{owner}dynamic_sampling must be one of {DYNAMIC_SAMPLING}, got {mode!r}")
    if std is not None and not (_is_number(std) and std >= 0):
        raise ValueError(
            f"{owner}dynamic_sampling_std must be a float >= 0 (the largest spread that counts as none), got {std!r}"
        )
    extra = max_resample_rollouts
    if extra is not None and (not isinstance(extra, (int, np.integer)) or isinstance(extra, bool) or extra < 0):
        raise ValueError(
            f"{owner}max_resample_rollouts must be an integer >= 0 (extra rollouts per update), got {max_resample_rollouts!r}"
        )


def check_multi_objective(weights: Any, aggregation: Any, owner: str = "") -> None:
    """Validate ``reward_weights`` (None or a mapping of reward names to finite numbers) and the aggregation."""
    if aggregation is not None and aggregation not in MULTI_OBJECTIVE_AGGREGATIONS:
        raise ValueError(
            f"{owner}multi_objective_aggregation must be one of {MULTI_OBJECTIVE_AGGREGATIONS}, got {aggregation!r}"
        )
    if weights is None:
        return
    if not isinstance(weights, Mapping) or not weights:
        raise ValueError(
            f"{owner}reward_weights must be None or a non-empty mapping of reward names to weights, got {weights!r}"
        )
    for name, weight in weights.items():
        if not isinstance(name, str) or not _is_number(weight):
            raise ValueError(f"{owner}reward_weights must map reward names (str) to finite numbers, got {name!r}: {weight!r}")


def check_ref_sync(sync: Any, steps: Any, alpha: Any, owner: str = "") -> None:
    """Validate ``sync_ref_model`` (bool), ``ref_model_sync_steps`` (int >= 1) and ``ref_model_mixup_alpha`` ([0, 1])."""
    if sync is not None and not isinstance(sync, (bool, np.bool_)):
        raise ValueError(f"{owner}sync_ref_model must be True or False, got {sync!r}")
    if steps is not None and (not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1):
        raise ValueError(f"{owner}ref_model_sync_steps must be an integer >= 1 (optimizer steps between syncs), got {steps!r}")
    if alpha is not None and not (_is_number(alpha) and 0 <= alpha <= 1):
        raise ValueError(f"{owner}ref_model_mixup_alpha must be a float in [0, 1] (1: copy the policy), got {alpha!r}")


__all__ = [
    "DYNAMIC_SAMPLING",
    "FOREIGN_NAMES",
    "IMPORTANCE_SAMPLING_LEVELS",
    "KL_ESTIMATORS",
    "LOSS_TYPES",
    "MULTI_OBJECTIVE_AGGREGATIONS",
    "check_dynamic_sampling",
    "check_multi_objective",
    "check_params",
    "check_ref_sync",
    "unexpected_keywords",
]
