"""The ``sb3-rtw`` command line (also ``python -m sb3_rtw``).

``sb3-rtw demo [--quick] [--planner gaussian|token|diffusion] [--out runs/demo] [--seed N]``
    SFT -> Run -> Walk on rtw_drive with the navtest table and figures (:func:`sb3_rtw.experiments.demo.run_demo`).
``sb3-rtw train --recipe NAME --config FILE.yaml``
    A recipe's stages with GRPO on rtw_drive, configured by a YAML file (``configs/``;
    :func:`sb3_rtw.experiments.training.train_recipe`).
``sb3-rtw eval MODEL.zip --suite navtest``
    The NAVSIM-format table of a saved model (:func:`sb3_rtw.experiments.evaluation.evaluate_model`).

Each sub-command imports its experiment module (:mod:`sb3_rtw.experiments`) only when it runs.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import Any


def _build_parser() -> argparse.ArgumentParser:
    from sb3_rtw.experiments.common import PLANNERS

    parser = argparse.ArgumentParser(prog="sb3-rtw", description="Run-then-Walk GRPO for Stable-Baselines3 on rtw_drive.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{demo,train,eval}")

    demo = sub.add_parser("demo", help="SFT -> Run -> Walk on rtw_drive, with the navtest table and figures")
    demo.add_argument("--quick", action="store_true", help="tiny budget (about 2 minutes): every step runs on small subsets")
    demo.add_argument("--planner", choices=sorted(PLANNERS), default="gaussian", help="planner head (default: gaussian)")
    demo.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    demo.add_argument("--run-epochs", type=float, default=None, help="override the Run stage length (epochs)")
    demo.add_argument("--walk-epochs", type=float, default=None, help="override the Walk stage length (epochs)")
    demo.add_argument("--rl-scenes", type=int, default=None, help="override the train scenes per stage epoch")
    demo.add_argument("--walk-delta", type=float, default=None, help="override the Walk endpoint step in metres (10)")
    demo.add_argument(
        "--threads", type=int, default=None, help="torch threads (default 1: the table is then the same on any machine)"
    )
    demo.add_argument("--no-progress-bar", action="store_true", help="hide the progress bars")

    train = sub.add_parser("train", help="run a recipe configured by a YAML file")
    train.add_argument(
        "--recipe", default=None, help="recipe name (run_then_walk, only_run, only_walk, walk_then_run, walk_and_run)"
    )
    train.add_argument("--config", required=True, help="YAML config (see configs/)")
    train.add_argument("--out", default=None, help="output folder (overrides the config's out)")
    train.add_argument("--seed", type=int, default=None, help="random seed (overrides the config's seed)")
    train.add_argument("--no-progress-bar", action="store_true", help="hide the progress bars")

    ev = sub.add_parser("eval", help="NAVSIM-format table of a saved model")
    ev.add_argument("model", help="model zip saved by GRPO")
    ev.add_argument("--suite", default="navtest", help="rtw_drive suite (train, navtest, navhard; default navtest)")
    ev.add_argument("--n-scenes", type=int, default=None, help="first N scenes of the suite (default: all)")
    ev.add_argument("--out", default=None, help="also write the markdown table to this file")
    return parser


def load_config(path: str) -> dict[str, Any]:
    """Read a YAML config of ``sb3-rtw train``."""
    import yaml

    if not os.path.exists(path):
        raise FileNotFoundError(f"--config: no such file {path!r}")
    with open(path) as f:
        config = yaml.safe_load(f) or {}
    if not isinstance(config, dict):
        raise ValueError(f"--config: {path} must hold a mapping, got {type(config).__name__}")
    return config


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sb3-rtw``; returns the exit status."""
    args = _build_parser().parse_args(argv)
    if args.command == "demo":
        from sb3_rtw.experiments.demo import DemoConfig, run_demo

        overrides: dict[str, Any] = dict(planner=args.planner, out=args.out, seed=args.seed)
        for name in ("run_epochs", "walk_epochs", "rl_scenes", "walk_delta", "threads"):
            if getattr(args, name) is not None:
                overrides[name] = getattr(args, name)
        config = DemoConfig.quick(**overrides) if args.quick else DemoConfig(**overrides)
        run_demo(config, progress_bar=not args.no_progress_bar)
    elif args.command == "train":
        config = load_config(args.config)
        if args.out is not None:
            config["out"] = args.out
        if args.seed is not None:
            config["seed"] = args.seed
        from sb3_rtw.experiments.training import train_recipe

        train_recipe(config, recipe=args.recipe, progress_bar=not args.no_progress_bar)
    else:
        from sb3_rtw.experiments.evaluation import evaluate_model

        evaluate_model(args.model, suite=args.suite, n_scenes=args.n_scenes, out=args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
