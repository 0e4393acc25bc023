"""The comparison's report: :func:`run_recipes` runs every trial, then the statistics, recipes.md and recipes.png."""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from sb3_rtw.experiments.common import atomic_file, write_text
from sb3_rtw.experiments.recipes.config import BASELINES, METRIC_TITLES, METRICS, ROW_TITLES, ROWS, RecipesConfig, trial_specs
from sb3_rtw.experiments.recipes.trials import _write_json, run_trials


def run_recipes(config: RecipesConfig, executor: Any = None, progress_bar: bool = True, verbose: int = 1) -> dict[str, Any]:
    """``sb3-rtw recipes``: every trial, then recipes.md, recipes.json and recipes.png in ``config.out``.

    :param config: the comparison
    :param executor: see :func:`run_trials` (None: in this process, with every trial's own progress bars)
    :param progress_bar: progress bars (over trials; inside trials too when run in this process)
    :param verbose: print the table and the paths
    :return: the summary written to recipes.json, plus ``paths``
    """
    os.makedirs(config.out, exist_ok=True)
    inner = progress_bar and executor is None
    sft_specs, other_specs = trial_specs(config, progress_bar=inner)
    results = run_trials(sft_specs, executor, progress_bar, desc="SFT")
    results += run_trials(other_specs, executor, progress_bar, desc="recipes")
    summary = summarize(results, config)
    paths = {
        "json": os.path.join(config.out, "recipes.json"),
        "markdown": os.path.join(config.out, "recipes.md"),
        "figure": os.path.join(config.out, "recipes.png"),
    }
    _write_json(paths["json"], summary)
    markdown = recipes_markdown(summary)
    write_text(paths["markdown"], markdown)
    plot_recipe_curves(summary, paths["figure"])
    if verbose:
        print(markdown)
        for name, path in paths.items():
            print(f"  {name:9s} {path}")
    return {**summary, "paths": paths}


# ---------------------------------------------------------------------------------------------- statistics


def mean_ci95(values: Iterable[float]) -> tuple[float, float | None]:
    """The mean and the half-width of its 95 % t-interval (None for fewer than two values)."""
    from scipy import stats

    x = np.asarray(list(values), dtype=np.float64)
    if len(x) == 0:
        return float("nan"), None
    if len(x) < 2:
        return float(x.mean()), None
    return float(x.mean()), float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))


def _stat(per_seed: Mapping[int, float]) -> dict[str, Any]:
    mean, ci = mean_ci95(per_seed.values())
    return {"mean": mean, "ci95": ci, "per_seed": {str(k): float(v) for k, v in sorted(per_seed.items())}}


def summarize(results: Sequence[Mapping[str, Any]], config: RecipesConfig) -> dict[str, Any]:
    """The recipes.json summary of trial results: per row and metric the mean, 95 % interval and per-seed values;
    the paired differences of Run-then-Walk against every row; mean curves; epochs to the best baseline."""
    by_row: dict[str, dict[int, Mapping[str, Any]]] = {}
    for result in results:
        by_row.setdefault(str(result["row"]), {})[int(result["seed"])] = result
    order = [r for r in ROWS if r in by_row] + sorted(r for r in by_row if r not in ROWS)
    table = {row: {m: _stat({s: r["metrics"][m] for s, r in by_row[row].items()}) for m in METRICS} for row in order}
    paired: dict[str, dict[str, Any]] = {}
    if "run_then_walk" in by_row:
        reference = by_row["run_then_walk"]
        for row in order:
            if row == "run_then_walk":
                continue
            seeds = sorted(set(reference) & set(by_row[row]))
            paired[row] = {
                m: _stat({s: reference[s]["metrics"][m] - by_row[row][s]["metrics"][m] for s in seeds}) for m in METRICS
            }
    curves = {row: _mean_curve([r["curve"] for r in by_row[row].values()]) for row in order}
    changes = {row: _mean_curve([_change(r["curve"]) for r in by_row[row].values()]) for row in order}
    return {
        "recipes": table,
        "paired": paired,
        "curves": curves,
        "curve_changes": changes,
        "epochs_to_best_baseline": epochs_to_best_baseline(curves),
        "transitions": {row: next(iter(by_row[row].values())).get("transitions", []) for row in order},
        "seconds": {row: float(np.mean([r.get("seconds", 0.0) for r in by_row[row].values()])) for row in order},
        "config": config.to_dict(),
    }


def _change(curve: Sequence[Mapping[str, float]]) -> list[dict[str, float]]:
    """A trial's curve minus its first point (the SFT checkpoint it starts from): what training changed."""
    if not curve:
        return []
    first = curve[0]
    return [{k: (v if k == "epoch" else v - first[k]) for k, v in point.items() if k in first} for point in curve]


def _mean_curve(curves: Sequence[Sequence[Mapping[str, float]]]) -> list[dict[str, Any]]:
    """Per epoch point (matched by epoch), the mean and 95 % interval of every metric over seeds."""
    points: dict[float, list[Mapping[str, float]]] = {}
    for curve in curves:
        for point in curve:
            points.setdefault(round(float(point["epoch"]), 6), []).append(point)
    out = []
    for epoch in sorted(points):
        entry: dict[str, Any] = {"epoch": epoch, "n": len(points[epoch])}
        for key in points[epoch][0]:
            if key != "epoch":
                mean, ci = mean_ci95(p[key] for p in points[epoch] if key in p)
                entry[key], entry[f"{key}_ci95"] = mean, ci
        out.append(entry)
    return out


def epochs_to_best_baseline(curves: Mapping[str, Sequence[Mapping[str, Any]]], metric: str = "pdms") -> dict[str, Any]:
    """The paper's Fig. 1 reading: the best baseline's final ``metric`` on the curve subset, and the first epoch at
    which Run-then-Walk's mean curve reaches it (linearly interpolated between points; None if it never does)."""
    finals = {row: curve[-1][metric] for row, curve in curves.items() if curve and _baseline_of(row) and metric in curve[-1]}
    if not finals or "run_then_walk" not in curves:
        return {"metric": metric, "baseline": None, "value": None, "run_then_walk_epochs": None}
    best = max(finals, key=finals.get)
    target = finals[best]
    reached = None
    curve = curves["run_then_walk"]
    for before, after in itertools.pairwise(curve):
        if after[metric] >= target:
            if before[metric] >= target:
                reached = before["epoch"]
            else:
                share = (target - before[metric]) / (after[metric] - before[metric])
                reached = before["epoch"] + share * (after["epoch"] - before["epoch"])
            break
    if reached is None and curve and curve[0][metric] >= target:
        reached = curve[0]["epoch"]
    return {
        "metric": metric,
        "baseline": best,
        "baseline_epochs": curves[best][-1]["epoch"],
        "value": target,
        "run_then_walk_epochs": reached,
    }


def _baseline_of(row: str) -> str | None:
    """The baseline recipe a row trains (``only_run_10ep`` -> ``only_run``), or None (sft, ppo, Run-then-Walk)."""
    for name in BASELINES:
        if row == name or row.startswith(f"{name}_"):
            return name
    return None


def _title(row: str) -> str:
    base = _baseline_of(row)
    if base is not None and row != base:
        return f"{ROW_TITLES[base]} ({row[len(base) + 1 : -2].replace('_', '.')} ep)"
    return ROW_TITLES.get(row, row)


def _cell(stat: Mapping[str, Any], signed: bool = False) -> str:
    fmt = "{:+.1f}" if signed else "{:.1f}"
    text = fmt.format(stat["mean"])
    return text if stat["ci95"] is None else f"{text} ± {stat['ci95']:.1f}"


def recipes_markdown(summary: Mapping[str, Any]) -> str:
    """recipes.md: the table (mean ± 95 % interval over seeds), the paired differences, the Fig. 1 reading."""
    config = summary["config"]
    seeds = config["seeds"]
    lines = [
        f"# Recipes on rtw_drive: {config['planner']} planner, {len(seeds)} seeds ({', '.join(map(str, seeds))})",
        "",
        f"{config['suite']} ({config['n_scenes'] or 'all'} scenes), mean x 100 ± the 95 % t-interval over seeds; every "
        f"recipe from the same SFT checkpoint per seed, at {config['epochs']:g} epochs of {config['rl_scenes']} train "
        f"scenes x {config['group_size']} plans (Walk reward {config['walk_reward']}, delta {config['delta']:g} m, "
        f"eta {config['eta']:g}, KL weight {config['beta']:g}{', no re-anchoring' if not config['reanchor'] else ''}).",
        "",
        "| Method | " + " | ".join(METRIC_TITLES[m] for m in METRICS) + " |",
        "|:---|" + "---:|" * len(METRICS),
    ]
    for row, stats in summary["recipes"].items():
        lines.append(f"| {_title(row)} | " + " | ".join(_cell(stats[m]) for m in METRICS) + " |")
    if "ppo" in summary["recipes"] and config["planner"] != "gaussian":
        lines += [
            "",
            f"The PPO row starts from the Gaussian planner's SFT checkpoint of each seed (SB3's PPO has no "
            f"{config['planner']} head), not from the SFT row above; it is the same in every planner's table.",
        ]
    if summary["paired"]:
        lines += [
            "",
            "Run-then-Walk minus each row, paired by seed (mean ± 95 % interval of the per-seed differences; an "
            "interval that excludes 0 is a difference larger than the seed-to-seed noise):",
            "",
            "| Run-then-Walk minus | " + " | ".join(METRIC_TITLES[m] for m in METRICS) + " |",
            "|:---|" + "---:|" * len(METRICS),
        ]
        for row, stats in summary["paired"].items():
            lines.append(f"| {_title(row)} | " + " | ".join(_cell(stats[m], signed=True) for m in METRICS) + " |")
    reach = summary["epochs_to_best_baseline"]
    if reach["baseline"] is not None:
        got = reach["run_then_walk_epochs"]
        lines += [
            "",
            f"Fig. 1 reading (curve subset: the first {config['curve_scenes']} {config['suite']} scenes): the best "
            f"baseline, {_title(reach['baseline'])}, ends at PDMS {reach['value']:.1f} after "
            f"{reach['baseline_epochs']:g} epochs; Run-then-Walk "
            + (f"reaches it after {got:.2f} epochs." if got is not None else "does not reach it within its budget."),
        ]
    lines.append("")
    return "\n".join(lines)


def plot_recipe_curves(summary: Mapping[str, Any], path: str, metrics: Sequence[str] = ("pdms", "ep", "nc")) -> str:
    """recipes.png, the paper's Fig. 1: ``metrics`` against epoch for every row. Top: the mean over seeds, the best
    baseline's final PDMS (dotted) and the epoch at which Run-then-Walk reaches it. Bottom: the change from each
    seed's SFT checkpoint, mean and 95 % band over seeds (the seeds' own levels, which differ more than the recipes
    do, cancel there)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reach = summary["epochs_to_best_baseline"]
    fig, axes = plt.subplots(2, len(metrics), figsize=(5 * len(metrics), 7.5), squeeze=False, sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    panels = ((summary["curves"], False), (summary.get("curve_changes", {}), True))
    for row_axes, (curves, band) in zip(axes, panels, strict=True):
        for ax, metric in zip(row_axes, metrics, strict=True):
            for i, (row, curve) in enumerate(curves.items()):
                if row == "sft" or not curve:
                    continue
                epochs = np.array([p["epoch"] for p in curve])
                mean = np.array([p.get(metric, np.nan) for p in curve])
                style = dict(lw=2.5) if row == "run_then_walk" else dict(lw=1.3, ls="--" if row == "ppo" else "-")
                ax.plot(epochs, mean, label=_title(row), color=colors[i % len(colors)], **style)
                if band:
                    ci = np.array([p.get(f"{metric}_ci95") or 0.0 for p in curve])
                    ax.fill_between(epochs, mean - ci, mean + ci, color=colors[i % len(colors)], alpha=0.12)
            name = METRIC_TITLES.get(metric, metric)
            if band:
                ax.axhline(0.0, color="k", lw=0.8)
                ax.set_title(f"{name}: change from SFT (95 % band over seeds)", fontsize=9)
                ax.set_xlabel("epoch")
            else:
                ax.set_title(name)
                if metric == reach["metric"] and reach["value"] is not None:
                    ax.axhline(reach["value"], color="k", ls=":", lw=1)
                    if reach["run_then_walk_epochs"] is not None:
                        ax.axvline(reach["run_then_walk_epochs"], color="k", ls=":", lw=1)
                        ax.set_title(
                            f"{name}: Run-then-Walk reaches the best baseline's final value at epoch "
                            f"{reach['run_then_walk_epochs']:.1f}",
                            fontsize=9,
                        )
            ax.set_ylabel(f"{name} (x 100)")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    config = summary["config"]
    fig.suptitle(
        f"{config['planner']} planner, mean over {len(config['seeds'])} seeds, first {config['curve_scenes']} "
        f"{config['suite']} scenes",
        fontsize=10,
    )
    fig.tight_layout()
    try:
        with atomic_file(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return path
