"""The ``sb3-rtw`` command line (also ``python -m sb3_rtw``).

``sb3-rtw demo [--quick] [--planner gaussian|token|diffusion] [--out runs/demo] [--seed N] [--resume DIR]``
    SFT -> Run -> Walk on rtw_drive with the navtest table and figures (:func:`sb3_rtw.experiments.demo.run_demo`).
``sb3-rtw train --recipe NAME --config FILE.yaml`` (or ``sb3-rtw train --resume DIR``)
    A recipe's stages with GRPO on rtw_drive, configured by a YAML file (``configs/``;
    :func:`sb3_rtw.experiments.training.train_recipe`), checked against its schema before anything runs.
``sb3-rtw recipes [--quick] [--planner ...] [--seeds 0 1 2 3 4] [--epochs 5] [--baseline-epochs 10] ...``
    Every recipe from one SFT checkpoint per seed at the same budget, with a PPO row: recipes.md, recipes.json,
    recipes.png (:func:`sb3_rtw.experiments.recipe_table.run_recipes`).
``sb3-rtw eval MODEL.zip --suite navtest``
    The NAVSIM-format table of a saved model (:func:`sb3_rtw.experiments.evaluation.evaluate_model`).

A mistake in the arguments or the config is one line on stderr naming the option or key and what it allows, with
exit status 2 (argparse's). Ctrl-C during training saves ``<out>/checkpoint.zip``, prints one line saying how to go
on (``--resume <out>``) and exits with status 130. Each sub-command imports its experiment module
(:mod:`sb3_rtw.experiments`) only when it runs.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from sb3_rtw.experiments.config import ConfigError  # the schema module: standard library only

#: exit status of a usage or config error (argparse's own)
EXIT_USAGE = 2


def build_parser() -> argparse.ArgumentParser:
    """The ``sb3-rtw`` argument parser (the docs' tests parse every ``sb3-rtw`` line of the docs with it)."""
    from sb3_rtw.experiments.common import PLANNERS

    parser = argparse.ArgumentParser(prog="sb3-rtw", description="Run-then-Walk GRPO for Stable-Baselines3 on rtw_drive.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{demo,train,recipes,eval}")

    demo = sub.add_parser("demo", help="SFT -> Run -> Walk on rtw_drive, with the navtest table and figures")
    demo.add_argument("--quick", action="store_true", help="a smoke test (about 30 s of CPU): every step runs, tiny subsets")
    demo.add_argument("--planner", choices=sorted(PLANNERS), default="gaussian", help="planner head (default: gaussian)")
    demo.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    demo.add_argument("--run-epochs", type=float, default=None, help="override the Run stage length (epochs)")
    demo.add_argument("--walk-epochs", type=float, default=None, help="override the Walk stage length (epochs)")
    demo.add_argument("--rl-scenes", type=int, default=None, help="override the train scenes per stage epoch")
    demo.add_argument("--walk-delta", type=float, default=None, help="override the Walk endpoint step in metres (10)")
    demo.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (default 1: the table is then the same on this machine; another CPU may differ a little)",
    )
    demo.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="STEPS",
        help="also save OUT/checkpoint.zip every STEPS timesteps",
    )
    demo.add_argument(
        "--resume",
        default=None,
        metavar="DIR",
        help="continue the interrupted demo in DIR (its own settings; other options ignored)",
    )
    demo.add_argument("--no-progress-bar", action="store_true", help="hide the progress bars")

    train = sub.add_parser("train", help="run a recipe configured by a YAML file")
    train.add_argument(
        "--recipe", default=None, help="recipe name (run_then_walk, only_run, only_walk, walk_then_run, walk_and_run)"
    )
    source = train.add_mutually_exclusive_group(required=True)
    source.add_argument("--config", help="YAML config (see configs/)")
    source.add_argument("--resume", metavar="DIR", help="continue the interrupted run in DIR (reads DIR/config.yaml)")
    train.add_argument("--out", default=None, help="output folder (overrides the config's out)")
    train.add_argument("--scenes", default=None, metavar="PATH",
                       help="train on NAVSIM metric caches (overrides the config's scenes; docs/navsim.md)")  # fmt: skip
    train.add_argument("--seed", type=int, default=None, help="random seed (overrides the config's seed)")
    train.add_argument("--threads", type=int, default=None, help="torch threads (overrides the config's threads)")
    train.add_argument("--device", default=None, help="torch device: auto, cpu, cuda, ... (overrides the config's device)")
    train.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="STEPS",
        help="also save OUT/checkpoint.zip every STEPS timesteps",
    )
    train.add_argument("--no-progress-bar", action="store_true", help="hide the progress bars")

    _add_recipes_parser(sub, PLANNERS)

    ev = sub.add_parser("eval", help="NAVSIM-format table of a saved model")
    ev.add_argument("model", help="model zip saved by GRPO")
    ev.add_argument("--suite", default="navtest", help="rtw_drive suite (train, navtest, navhard; default navtest)")
    ev.add_argument("--n-scenes", type=int, default=None, help="first N scenes of the suite (default: all)")
    ev.add_argument("--out", default=None, help="also write the markdown table to this file")
    ev.add_argument("--scenes", default=None, metavar="PATH", help="NAVSIM metric caches instead of --suite (docs/navsim.md)")
    ev.add_argument("--csv", default=None, metavar="FILE", help="with --scenes: per-token scores in NAVSIM's CSV layout")
    ev.add_argument("--no-progress-bar", action="store_true", help="hide the progress bar")
    return parser


def _add_recipes_parser(sub: Any, planners: Any) -> None:
    """``sb3-rtw recipes``: the options of :class:`sb3_rtw.experiments.recipe_table.RecipesConfig` (None: its default)."""
    rec = sub.add_parser("recipes", help="every recipe from one SFT per seed at the same budget, with PPO: the paper's table")
    rec.add_argument("--quick", action="store_true", help="tiny budget (under 5 minutes on 2 cores), 2 seeds")
    rec.add_argument("--planner", choices=sorted(planners), default=None, help="planner head (default: gaussian)")
    rec.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds (default: 0 1 2 3 4)")
    rec.add_argument("--epochs", type=float, default=None, help="total budget of every recipe in epochs (default 5)")
    rec.add_argument("--baseline-epochs", type=float, default=None, help="also run the four baselines this long (e.g. 10)")
    rec.add_argument("--suite", choices=("navtest", "navhard"), default=None, help="evaluation suite (default navtest)")
    rec.add_argument("--n-scenes", type=int, default=None, help="first N scenes of the suite in the tables (default: all)")
    rec.add_argument("--walk-reward", choices=("dac", "dac_nc", "dac_nc_ttc", "released"), default=None,
                     help="Walk safety terms (default dac_nc, the paper's; released: the release's TTC gate)")  # fmt: skip
    rec.add_argument("--delta", "--walk-delta", type=float, nargs="+", default=None, dest="delta",
                     help="Walk endpoint step in metres (default 10); several values: one table each (a sweep)")  # fmt: skip
    rec.add_argument("--eta", type=float, default=None, help="Walk endpoint decrement per step (default 0.2)")
    rec.add_argument("--beta", type=float, default=None, help="KL weight of every stage (default 1e-3, the release's)")
    rec.add_argument("--no-reanchor", action="store_true", help="keep the SFT policy as KL reference in every stage")
    rec.add_argument("--no-ppo", action="store_true", help="leave out the PPO row")
    rec.add_argument("--learning-rate", type=float, nargs="+", default=None,
                     help="GRPO learning rate of every stage; several values: one table each (the regime study)")  # fmt: skip
    rec.add_argument("--protocol", choices=("equal", "paper"), default=None,
                     help="equal: every recipe --epochs (default); paper: the paper's budgets (Only Run 3, RtW 3 + 2, "
                     "other baselines 10, scaled by --epochs / 5)")  # fmt: skip
    rec.add_argument("--run-stop", choices=("fixed", "plateau"), default=None,
                     help="plateau: Run-then-Walk's Run also stops once EP stops improving (the paper's rule)")  # fmt: skip
    rec.add_argument("--walk-and-run", choices=("alternate", "mixed", "both"), default=None,
                     help="Walk-and-Run reading: alternating Run / Walk epochs (default), the mixed reward "
                     "(≈ Only Run by construction) or both rows")  # fmt: skip
    rec.add_argument("--threads", type=int, default=None, help="torch threads per trial (default 1)")
    rec.add_argument("--workers", type=int, default=1, help="trials run in parallel processes (default 1)")
    rec.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                     help="run the trials as Ray tasks on the cluster at ADDRESS (auto, host:6379, ray://host:10001); "
                     "without ADDRESS: RAY_ADDRESS, else the cluster started on this machine, else a new local Ray "
                     "(extra [ray]; docs/distributed.md)")  # fmt: skip
    rec.add_argument("--out", default=None, help="output folder (default runs/recipes; runs/recipes_quick with --quick)")
    rec.add_argument("--no-progress-bar", action="store_true", help="hide the progress bars")


def recipes_config(args: argparse.Namespace) -> Any:
    """The :class:`~sb3_rtw.experiments.recipe_table.RecipesConfig` of parsed ``sb3-rtw recipes`` options."""
    from sb3_rtw.experiments.recipe_table import RecipesConfig

    overrides: dict[str, Any] = {}
    names = ("planner", "epochs", "baseline_epochs", "suite", "n_scenes", "walk_reward", "eta", "beta")
    for name in (*names, "protocol", "run_stop", "walk_and_run", "threads", "out"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    for name in ("delta", "learning_rate"):  # a sweep's first value; recipes_sweep gives all of them
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)[0]
    if args.seeds is not None:
        overrides["seeds"] = tuple(args.seeds)
    if args.no_reanchor:
        overrides["reanchor"] = False
    if args.no_ppo:
        overrides["ppo"] = False
    if args.quick:
        overrides.setdefault("out", "runs/recipes_quick")
    config = _checked_options(RecipesConfig.quick if args.quick else RecipesConfig, overrides)
    from sb3_rtw.experiments.evaluation import check_n_scenes

    check_n_scenes(config.n_scenes, config.suite)  # before any SFT runs (the tables are made at the end)
    return config


def recipes_sweep(args: argparse.Namespace) -> tuple[str, list[float]] | None:
    """The swept option and its values when ``--learning-rate`` or ``--delta`` has several values, else None."""
    swept = [(name, list(getattr(args, name))) for name in ("learning_rate", "delta") if len(getattr(args, name) or ()) > 1]
    if len(swept) > 1:
        raise ConfigError("--learning-rate", "and --delta cannot both have several values (one sweep at a time)")
    if swept and len(set(swept[0][1])) != len(swept[0][1]):
        raise ConfigError(f"--{swept[0][0].replace('_', '-')}", f"the values of a sweep must be distinct, got {swept[0][1]}")
    return swept[0] if swept else None


def _checked_options(make: Callable[..., Any], overrides: dict[str, Any]) -> Any:
    """``make(**overrides)`` (a config class), its ``ValueError`` turned into the one-line usage error."""
    try:
        return make(**overrides)
    except ValueError as error:
        raise ConfigError("", f"bad option: {error}") from None


def _recipes(args: argparse.Namespace) -> Any:
    from sb3_rtw.experiments.recipe_table import run_recipes, run_sweep

    config = recipes_config(args)
    sweep = recipes_sweep(args)
    for name, values in [sweep] if sweep else []:
        for value in values:
            _checked_options(type(config), {**config.to_dict(), "seeds": config.seeds, name: value})
    if args.workers < 1:
        raise ConfigError("--workers", f"must be a positive integer, got {args.workers}")
    executor: Any = contextlib.nullcontext(None)  # the trials in this process
    if args.ray is not None:
        if args.workers != 1:
            raise ConfigError("--ray", "runs the trials as Ray tasks; leave out --workers")
        from sb3_rtw.experiments.distributed import RayExecutor

        executor = RayExecutor(args.ray or None, num_cpus=config.threads)
    elif args.workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        executor = ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn"))
    with executor as running:
        if sweep:
            return run_sweep(config, *sweep, executor=running, progress_bar=not args.no_progress_bar)
        return run_recipes(config, executor=running, progress_bar=not args.no_progress_bar)


#: the parser under its former private name
_build_parser = build_parser


def load_config(path: str) -> dict[str, Any]:
    """Read a YAML config of ``sb3-rtw train`` (not yet checked against the schema; see ``load_train_config``)."""
    import yaml

    if not os.path.exists(path):
        raise FileNotFoundError(f"--config: no such file {path!r}")
    with open(path) as f:
        config = yaml.safe_load(f) or {}
    if not isinstance(config, dict):
        raise ValueError(f"--config: {path} must hold a mapping, got {type(config).__name__}")
    return config


def _fail(command: str, message: str, status: int) -> int:
    print(f"sb3-rtw {command}: {message}", file=sys.stderr, flush=True)
    return status


def _demo(args: argparse.Namespace) -> Any:
    from sb3_rtw.experiments.demo import DemoConfig, run_demo

    if args.resume:
        config = DemoConfig.load(args.resume)
        return run_demo(config, progress_bar=not args.no_progress_bar, resume=True)
    overrides: dict[str, Any] = dict(planner=args.planner, out=args.out, seed=args.seed)
    for name in ("run_epochs", "walk_epochs", "rl_scenes", "walk_delta", "threads", "checkpoint_every"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    config = _checked_options(DemoConfig.quick if args.quick else DemoConfig, overrides)
    return run_demo(config, progress_bar=not args.no_progress_bar)


def _train(args: argparse.Namespace) -> Any:
    from sb3_rtw.experiments.config import load_train_config
    from sb3_rtw.experiments.training import resume_config, train_recipe

    if args.resume:
        config, source = resume_config(args.resume), os.path.join(args.resume, "config.yaml")
    else:
        config, source = load_train_config(args.config, recipe=args.recipe), args.config
    if args.device is not None:
        from sb3_rtw.experiments.config import check_device

        check_device(args.device, "--device")
    for name in ("out", "seed", "threads", "device", "checkpoint_every", "scenes"):
        if getattr(args, name) is not None:
            if args.resume and name in ("out", "seed", "scenes"):
                raise ConfigError(f"--{name}", f"cannot change a resumed run (its folder and seed are in {source})")
            config[name] = getattr(args, name)
    return train_recipe(
        config, recipe=args.recipe, progress_bar=not args.no_progress_bar, resume=bool(args.resume), source=source
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sb3-rtw``; returns the exit status (0, 2 for a usage or config error, 130 after Ctrl-C)."""
    args = build_parser().parse_args(argv)
    from sb3_rtw.experiments.checkpoints import EXIT_INTERRUPTED, Interrupted

    try:
        if args.command == "demo":
            _demo(args)
        elif args.command == "train":
            _train(args)
        elif args.command == "recipes":
            _recipes(args)
        else:
            from sb3_rtw.experiments.evaluation import evaluate_model

            evaluate_model(
                args.model, suite=args.suite, n_scenes=args.n_scenes, out=args.out, progress_bar=not args.no_progress_bar,
                scenes=args.scenes, csv=args.csv,
            )  # fmt: skip
    except (ConfigError, FileNotFoundError) as error:
        return _fail(args.command, str(error), EXIT_USAGE)
    except Interrupted as error:
        return _fail(args.command, str(error), EXIT_INTERRUPTED)
    except KeyboardInterrupt:
        return _fail(args.command, "interrupted", EXIT_INTERRUPTED)
    return 0


if __name__ == "__main__":
    sys.exit(main())
