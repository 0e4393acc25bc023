"""The parts of issue 20's studies that ``sb3-rtw recipes`` does not run as one command (docs/run_then_walk.md).

    nice -n 10 .venv/bin/python benchmarks/recipes_partial.py run DELTA        # the delta study's Walk-bearing rows
    .venv/bin/python benchmarks/recipes_partial.py aggregate delta runs/delta_gaussian 2.5 5 10
    .venv/bin/python benchmarks/recipes_partial.py delta-table                  # the docs' per-seed delta table

``run`` trains the ``only_walk``, ``walk_and_run``, ``walk_then_run`` and ``run_then_walk`` trials of
``RecipesConfig(planner="gaussian", seeds=(5, 6), learning_rate=1e-5, delta=DELTA, ppo=False, n_scenes=512)`` in
``runs/delta_gaussian/delta_<DELTA>`` (three processes), from the SFT checkpoints of the regime study
(``runs/regime_gaussian/learning_rate_1e-05``, copied in; an SFT trial does not depend on delta). ``aggregate``
builds the sweep tables (``partial_sweep.md``, ``.json``, ``.png``) from whatever trials are stored, each table over
the seeds for which every row finished. ``delta-table`` prints PDMS per seed and the Walk stages' endpoint activity.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import multiprocessing
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from sb3_rtw.experiments import recipe_table as rc
from sb3_rtw.experiments.recipe_table import sweep as sw

BASE = rc.RecipesConfig(planner="gaussian", seeds=(5, 6), ppo=False, n_scenes=512)
WALK_ROWS = ("only_walk", "walk_and_run", "walk_then_run", "run_then_walk")


def run(delta: float) -> None:
    config = dataclasses.replace(BASE, learning_rate=1e-5, delta=delta, out=f"runs/delta_gaussian/delta_{delta:g}")
    for seed in config.seeds:
        target = os.path.dirname(rc.sft_path(config, seed))
        if not os.path.exists(target):
            shutil.copytree(f"runs/regime_gaussian/learning_rate_1e-05/seed_{seed}/sft", target)
    sft, rest = rc.trial_specs(config)
    start = time.perf_counter()
    with ProcessPoolExecutor(3, mp_context=multiprocessing.get_context("spawn")) as executor:
        chosen = [s for s in rest if s.row in WALK_ROWS]
        results = rc.run_trials(sft, progress_bar=False) + rc.run_trials(chosen, executor=executor, progress_bar=False)
    summary = rc.summarize(results, config)
    rc.trials._write_json(os.path.join(config.out, "recipes.json"), summary)
    with open(os.path.join(config.out, "recipes.md"), "w") as f:
        f.write(rc.recipes_markdown(summary))
    print(rc.recipes_markdown(summary))
    print(f"wall {time.perf_counter() - start:.0f} s")


def _table(folder: str, config: rc.RecipesConfig) -> dict:
    results = []
    for path in sorted(glob.glob(os.path.join(folder, "seed_*", "*", "result.json"))):
        with open(path) as f:
            results.append(json.load(f))
    rows = {r["row"] for r in results}
    complete = [s for s in config.seeds if {r["row"] for r in results if r["seed"] == s} == rows]
    results = [r for r in results if r["seed"] in complete]  # only seeds with every row: paired, like for like
    summary = rc.summarize(results, dataclasses.replace(config, seeds=tuple(complete)))
    rc.trials._write_json(os.path.join(folder, "partial.json"), summary)
    with open(os.path.join(folder, "partial.md"), "w") as f:
        f.write(rc.recipes_markdown(summary))
    rc.plot_recipe_radar(summary, os.path.join(folder, "partial_radar.png"))
    return summary


def aggregate(option: str, out: str, values: list[float]) -> None:
    tables = {}
    for value in values:
        extra = {"learning_rate": 1e-5} if option == "delta" else {}
        folder = os.path.join(out, f"{option}_{value:g}")
        if glob.glob(os.path.join(folder, "seed_*", "*", "result.json")):
            tables[f"{value:g}"] = _table(folder, dataclasses.replace(BASE, **{option: value}, **extra))
    result = {"option": option, "values": values, "tables": tables, "config": BASE.to_dict()}
    rc.trials._write_json(os.path.join(out, "partial_sweep.json"), result)
    markdown = sw.sweep_markdown(result)
    with open(os.path.join(out, "partial_sweep.md"), "w") as f:
        f.write(markdown)
    sw.plot_sweep(result, os.path.join(out, "partial_sweep.png"))
    print(markdown)


def delta_table(deltas: tuple[str, ...] = ("2.5", "5", "10")) -> None:
    titles = {**rc.ROW_TITLES, "only_run": "Only Run (no Walk term)"}
    print(
        "| row | " + " | ".join(f"delta {d} m: PDMS (seed 5, 6) | k >= 1 / R_end varies in Walk stages" for d in deltas) + " |"
    )
    print("|:---|" + "---:|---:|" * len(deltas))
    for row in ("sft", *WALK_ROWS, "only_run"):
        cells = []
        for d in deltas:
            results = []
            for seed in (5, 6):
                path = f"runs/delta_gaussian/delta_{d}/seed_{seed}/{row}/result.json"
                results.append(json.load(open(path)) if os.path.exists(path) else None)
            walk = [p for r in results if r for p in r.get("walk_terms", []) if p["stage"].startswith("walk")]
            activity = "-"
            if walk and row != "walk_then_run":  # its sub-stages have their own deltas
                active = 100 * np.mean([p[f"endpoint_active@{d}"] for p in walk])
                activity = f"{active:.0f} % / {100 * np.mean([p[f'endpoint_varies@{d}'] for p in walk]):.0f} %"
            cells += [", ".join(f"{r['metrics']['pdms']:.1f}" if r else "-" for r in results), activity]
        print(f"| {titles[row]} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    command, args = sys.argv[1], sys.argv[2:]
    if command == "run":
        run(float(args[0]))
    elif command == "aggregate":
        aggregate(args[0], args[1], [float(v) for v in args[2:]])
    elif command == "delta-table":
        delta_table()
    else:
        raise SystemExit(f"command must be one of run, aggregate, delta-table, got {command!r}")
