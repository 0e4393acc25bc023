"""GRPO in RL Baselines3 Zoo (rl-zoo3): :func:`register` adds it to every table rl-zoo3 looks an algorithm up in.

rl-zoo3 keeps its algorithms in ``rl_zoo3.ALGOS`` (``--algo`` choices, training, ``enjoy``), its Optuna samplers in
``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` (``-optimize``) and the converters of a study's best trial in
``HYPERPARAMS_CONVERTER`` (``--trial-id`` / ``--study-name``). :func:`register` adds ``"grpo"`` to the three, with
:func:`sample_grpo_params` as the sampler; it imports nothing of rtw_drive (``--gym-packages rtw_drive`` or
``import rtw_drive`` registers its envs).

rl-zoo3 builds its ``--algo`` choices before it imports any user module, so a command it runs itself
(``python -m rl_zoo3.enjoy``, ``python -m rl_zoo3.train``, ``rl_zoo3 ...``) sees GRPO only through the module rl-zoo3
imports for custom environments, ``custom_envs``: ``examples/zoo_plugin/custom_envs.py`` calls :func:`register`, so
``PYTHONPATH=examples/zoo_plugin python -m rl_zoo3.enjoy --algo grpo ...`` works. ``examples/train_zoo.py`` registers
it in-process (training and ``-optimize``).
"""

from __future__ import annotations

from typing import Any

#: the hyperparameters :func:`sample_grpo_params` draws, with their candidate values (categorical) or log ranges
GRPO_SEARCH_SPACE: dict[str, Any] = {
    "learning_rate": (1e-5, 3e-3),
    "group_size": [4, 8, 16],
    "batch_size": [1, 4, 16, 32],
    "n_epochs": [1, 4, 10],
    "minibatch_size": [None, 64, 256],
    "clip_range": [0.1, 0.2, 0.3],
    "beta": [0.0, 0.001, 0.04],
    "scale_rewards": ["group", "batch", "none"],
    "max_grad_norm": (0.3, 2.0),
}


def sample_grpo_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """rl-zoo3's Optuna sampler for GRPO (the signature of ``rl_zoo3.hyperparams_opt``'s samplers).

    Draws the keys of :data:`GRPO_SEARCH_SPACE` as GRPO keyword arguments. The policy (``policy_kwargs``, e.g.
    ``action_scale: box`` for rtw_drive's plan in metres) is left to the hyperparameter file.

    :param trial: the Optuna trial
    :param n_actions: unused (rl-zoo3 passes it for action-noise samplers)
    :param n_envs: unused
    :param additional_args: unused
    """
    params: dict[str, Any] = {}
    for name, space in GRPO_SEARCH_SPACE.items():
        if isinstance(space, tuple):
            params[name] = trial.suggest_float(name, space[0], space[1], log=True)
        else:
            params[name] = trial.suggest_categorical(name, space)
    return params


def convert_grpo_params(params: dict[str, Any]) -> dict[str, Any]:
    """A study's trial parameters as GRPO keyword arguments (they are GRPO's names already)."""
    return {name: value for name, value in params.items() if name in GRPO_SEARCH_SPACE}


def register() -> None:
    """Add GRPO to rl-zoo3's algorithm, sampler and converter tables under ``"grpo"`` (idempotent)."""
    import rl_zoo3
    import rl_zoo3.hyperparams_opt

    from sb3_rtw.grpo import GRPO

    rl_zoo3.ALGOS["grpo"] = GRPO  # the dict rl_zoo3.utils, train, enjoy and exp_manager share
    rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER["grpo"] = sample_grpo_params
    rl_zoo3.hyperparams_opt.HYPERPARAMS_CONVERTER["grpo"] = convert_grpo_params


__all__ = ["GRPO_SEARCH_SPACE", "convert_grpo_params", "register", "sample_grpo_params"]
