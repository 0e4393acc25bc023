"""Train GRPO with RL Baselines3 Zoo (rl-zoo3), registered as a third-party algorithm.

:func:`sb3_rtw.zoo.register` adds ``"grpo"`` to rl-zoo3's algorithm table (``rl_zoo3.ALGOS``) and to its Optuna
sampler and converter tables, so that every zoo feature works with it: hyperparameter files, evaluation, checkpoints,
TensorBoard and ``-optimize``. The hyperparameters live in examples/hyperparams/grpo.yml (CartPole-v1 and rtw_drive).

    .venv/bin/python examples/train_zoo.py --algo grpo --env CartPole-v1 -n 20000
    .venv/bin/python examples/train_zoo.py --algo grpo --env rtw_drive/Train-v0 -n 4096
    .venv/bin/python examples/train_zoo.py --algo grpo --env CartPole-v1 -n 20000 -optimize --n-trials 10
    .venv/bin/python examples/train_zoo.py enjoy --algo grpo --env CartPole-v1 -f logs --no-render

Any rl-zoo3 ``train`` argument works (``--conf-file`` defaults to the bundled grpo.yml when the algorithm is grpo and
no file is given; ``-f`` sets the log folder, ``--eval-freq`` the evaluation period, ...); ``enjoy`` takes rl-zoo3's
``enjoy`` arguments. rl-zoo3's own commands (``python -m rl_zoo3.enjoy --algo grpo``) find GRPO through
``examples/zoo_plugin/custom_envs.py`` on ``PYTHONPATH`` (see :mod:`sb3_rtw.zoo`).
"""

from __future__ import annotations

import os
import sys

import rl_zoo3.enjoy
import rl_zoo3.train
import rtw_drive  # noqa: F401  (registers the rtw_drive/* gymnasium ids)

from sb3_rtw.zoo import register

HYPERPARAMS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "hyperparams", "grpo.yml")


def main(argv: list[str] | None = None) -> None:
    """``[enjoy] ARGS``: rl-zoo3's ``train`` (default) or ``enjoy`` with GRPO registered."""
    register()
    argv = list(sys.argv[1:] if argv is None else argv)
    command = rl_zoo3.train.train
    if argv[:1] == ["enjoy"]:
        argv, command = argv[1:], rl_zoo3.enjoy.enjoy
    elif "--algo" in argv and argv[argv.index("--algo") + 1] == "grpo" and not {"-conf", "--conf-file"} & set(argv):
        argv += ["--conf-file", HYPERPARAMS]
    sys.argv = [sys.argv[0], *argv]
    command()


if __name__ == "__main__":
    main()
