"""The recipe comparison (``sb3-rtw recipes``), timed; or a sweep of one GRPO setting over chosen rows.

Without ``--sweep-learning-rate`` it runs ``sb3-rtw recipes`` with the given options (every option of that command,
e.g. ``--quick``, ``--planner diffusion --seeds 0 1 2 3 4``) and prints the wall time of the whole comparison and
the mean time of each row's trials. With it, it runs only the ``--rows`` trials (default ``only_run``) for each
learning rate, from the same SFT checkpoint per seed, and prints the final NAVSIM columns per learning rate: how
the numbers in docs/run_then_walk.md ("The learning rate on rtw_drive") were measured.

    .venv/bin/python benchmarks/bench_recipes.py --quick
    .venv/bin/python benchmarks/bench_recipes.py --quick --learning-rate 1e-6 1e-5 1e-4 --no-ppo   # a timed sweep
    .venv/bin/python benchmarks/bench_recipes.py --seeds 0 --epochs 3 --n-scenes 256 \\
        --sweep-learning-rate 1e-6 3e-6 1e-5 --rows only_run
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

from sb3_rtw import cli
from sb3_rtw.experiments import recipe_table as rc


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], add_help=False)
    parser.add_argument("--sweep-learning-rate", type=float, nargs="+", default=None, help="learning rates to sweep")
    parser.add_argument("--rows", nargs="+", default=["only_run"], help="rows of the sweep (recipe names or ppo)")
    own, rest = parser.parse_known_args(argv)
    args = cli.build_parser().parse_args(["recipes", *rest])
    config = cli.recipes_config(args)
    start = time.perf_counter()
    sweep = cli.recipes_sweep(args)
    if own.sweep_learning_rate is None and sweep is not None:  # several --learning-rate / --delta values
        result = rc.run_sweep(config, *sweep, progress_bar=not args.no_progress_bar)
        print(f"\nwall time {time.perf_counter() - start:.0f} s; mean seconds per trial of each row and value:")
        for value, table in result["tables"].items():
            print(f"  {sweep[0]} {value}: " + ", ".join(f"{row} {s:.0f}" for row, s in table["seconds"].items()))
        return
    if own.sweep_learning_rate is None:
        summary = rc.run_recipes(config, progress_bar=not args.no_progress_bar)
        print(f"\nwall time {time.perf_counter() - start:.0f} s; mean seconds per trial of each row:")
        for row, seconds in summary["seconds"].items():
            print(f"  {row:16s} {seconds:.0f}")
        return
    print("| learning rate | row | " + " | ".join(rc.METRIC_TITLES[m] for m in rc.METRICS) + " |")
    print("|---|---|" + "---:|" * len(rc.METRICS))
    sft_done = False
    for lr in own.sweep_learning_rate:
        swept = dataclasses.replace(config, learning_rate=lr)
        sft_specs, rest_specs = rc.trial_specs(swept)
        sft = rc.run_trials(sft_specs, progress_bar=False)  # the SFT does not depend on the learning rate: reused
        if not sft_done:
            for result in sft:
                cells = " | ".join(f"{result['metrics'][m]:.1f}" for m in rc.METRICS)
                print(f"| SFT | sft (seed {result['seed']}) | {cells} |", flush=True)
            sft_done = True
        chosen = [s for s in rest_specs if s.row in own.rows]
        for result in rc.run_trials(chosen, progress_bar=False):
            cells = " | ".join(f"{result['metrics'][m]:.1f}" for m in rc.METRICS)
            print(f"| {lr:g} | {result['row']} (seed {result['seed']}) | {cells} |", flush=True)
    print(f"\nwall time {time.perf_counter() - start:.0f} s (outputs in {os.path.abspath(config.out)})")


if __name__ == "__main__":
    main(sys.argv[1:])
