"""GRPO's hyperparameter vocabulary and checks: the allowed values, TRL's and PPO's names for them, validation.

Kept apart from :mod:`sb3_rtw.grpo` so that the algorithm module reads as the algorithm. Every check raises a
``ValueError`` naming the parameter and the allowed values; keyword arguments GRPO does not take raise a
``TypeError`` naming GRPO's equivalent where TRL's ``GRPOConfig`` or SB3's ``PPO`` spell it differently.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_rtw.buffers import SCALE_REWARDS
from sb3_rtw.replay import REPLAY_MODES

LOSS_TYPES = ("grpo", "bnpo", "dr_grpo")
KL_ESTIMATORS = ("k3", "exact")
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
        if params["loss_type"] in ("dapo", "cispo", "sapo", "luspo"):
            hint = " (TRL's 'dapo' divides by the tokens of the batch: that is 'bnpo' here; see docs/grpo.md)"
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


__all__ = ["FOREIGN_NAMES", "KL_ESTIMATORS", "LOSS_TYPES", "check_params", "unexpected_keywords"]
