"""The comparison's report: :func:`run_recipes` runs every trial, then the statistics, recipes.md and recipes.png."""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from sb3_rtw.experiments.common import save_figure, write_text
from sb3_rtw.experiments.recipe_table.config import (
    BASELINES,
    METRIC_TITLES,
    METRICS,
    ROW_TITLES,
    ROWS,
    RecipesConfig,
    trial_specs,
)
from sb3_rtw.experiments.recipe_table.trials import D_E_QUANTILES, WALK_TERM_DELTAS, _write_json, run_trials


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
        "radar": os.path.join(config.out, "recipes_radar.png"),
    }
    plots = {"figure": plot_recipe_curves, "radar": plot_recipe_radar}
    write_outputs(paths, summary, recipes_markdown(summary), plots, verbose)
    return {**summary, "paths": paths}


def write_outputs(
    paths: Mapping[str, str],
    result: Mapping[str, Any],
    markdown: str,
    plots: Mapping[str, Callable[[Mapping[str, Any], str], Any]],
    verbose: bool,
) -> None:
    """Write a command's outputs (each atomically): ``result`` to ``paths["json"]``, ``markdown`` to
    ``paths["markdown"]``, and each figure ``plots[key](result, paths[key])``; print the table and the paths.

    :param paths: output file per kind (``json``, ``markdown`` and one per key of ``plots``)
    :param result: the JSON-serialisable result
    :param markdown: the markdown report
    :param plots: figure functions by the key of their path
    :param verbose: print the markdown and the paths
    """
    _write_json(paths["json"], result)
    write_text(paths["markdown"], markdown)
    for key, plot in plots.items():
        plot(result, paths[key])
    if verbose:
        print(markdown)
        for name, path in paths.items():
            print(f"  {name:9s} {path}")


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
    versus_sft: dict[str, dict[str, Any]] = {}
    if "sft" in by_row:
        for row in order:
            if row == "sft":
                continue
            seeds = sorted(set(by_row["sft"]) & set(by_row[row]))
            versus_sft[row] = {
                m: _stat({s: by_row[row][s]["metrics"][m] - by_row["sft"][s]["metrics"][m] for s in seeds}) for m in METRICS
            }
    extras = {
        row: {
            key: _stat({s: float(r[key]) for s, r in by_row[row].items() if r.get(key) is not None})
            for key in ("kl_to_sft", "trained_epochs")
            if any(r.get(key) is not None for r in by_row[row].values())
        }
        for row in order
    }
    curves = {row: _mean_curve([r["curve"] for r in by_row[row].values()]) for row in order}
    changes = {row: _mean_curve([_change(r["curve"]) for r in by_row[row].values()]) for row in order}
    return {
        "recipes": table,
        "paired": paired,
        "curves": curves,
        "curve_changes": changes,
        "epochs_to_best_baseline": epochs_to_best_baseline(curves),
        "versus_sft": versus_sft,
        "extras": extras,
        "walk_terms": walk_terms_summary(by_row),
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
    """The paper's Fig. 1 reading, from the first update on: the best baseline *among those that end above their
    starting (SFT) point*, its final ``metric`` on the curve subset, and the first epoch after training starts at which
    Run-then-Walk's mean curve reaches it (linearly interpolated between points; None if it never does).

    The SFT starting point is not a point of training: a baseline that ends at or below SFT is no target (Run-then-Walk
    would "reach" it at epoch 0), and ``improves_on_sft`` lists the rows, Run-then-Walk included, that end above it
    (empty: no recipe improves on SFT, and ``baseline`` is None).
    """
    empty = {"metric": metric, "baseline": None, "value": None, "run_then_walk_epochs": None, "improves_on_sft": []}
    improving = [
        row
        for row, curve in curves.items()
        if len(curve) >= 2 and (_baseline_of(row) or row == "run_then_walk") and curve[-1][metric] > curve[0][metric]
    ]
    empty["improves_on_sft"] = improving
    finals = {row: curves[row][-1][metric] for row in improving if _baseline_of(row)}
    if not finals or "run_then_walk" not in curves:
        return empty
    best = max(finals, key=finals.get)
    target = finals[best]
    reached = None
    curve = curves["run_then_walk"]
    for before, after in itertools.pairwise(curve):
        if after[metric] >= target:  # the first point, SFT, is below the target (the baseline improved on it)
            if before[metric] >= target:
                reached = before["epoch"]
            else:
                share = (target - before[metric]) / (after[metric] - before[metric])
                reached = before["epoch"] + share * (after["epoch"] - before["epoch"])
            break
    return {
        "metric": metric,
        "baseline": best,
        "baseline_epochs": curves[best][-1]["epoch"],
        "value": target,
        "run_then_walk_epochs": reached,
        "improves_on_sft": improving,
    }


def walk_terms_summary(by_row: Mapping[str, Mapping[int, Mapping[str, Any]]]) -> dict[str, Any]:
    """From the trials' per-rollout Walk-term records: the d_E quantiles of the starting checkpoint's samples (the
    first rollout of every recipe trial; mean over seeds of the per-seed quantiles) and, per row and per stage kind
    (``run``, ``walk``, ``walk_and_run``: the stage name without its index), the mean over rollouts and seeds of each
    activity share at each endpoint step of :data:`WALK_TERM_DELTAS`."""
    first: dict[int, Mapping[str, Any]] = {}
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for row, trials in by_row.items():
        for seed, result in trials.items():
            points = result.get("walk_terms") or []
            if points:
                first.setdefault(seed, points[0])
        per_kind: dict[str, list[Mapping[str, Any]]] = {}
        for result in trials.values():
            for point in result.get("walk_terms") or []:
                per_kind.setdefault(str(point["stage"]).rstrip("0123456789").rstrip("_"), []).append(point)
        if per_kind:
            rows[row] = {
                kind: {k: float(np.nanmean([p[k] for p in points])) for k in points[0] if "@" in k}
                | {"rollouts": float(len(points))}
                for kind, points in per_kind.items()
            }
    start = {f"d_E_q{q:g}": _stat({s: float(p[f"d_E_q{q:g}"]) for s, p in first.items()}) for q in D_E_QUANTILES if first}
    for delta in WALK_TERM_DELTAS:
        for key in ("endpoint_active", "endpoint_varies", "gate_varies"):
            name = f"{key}@{delta:g}"
            if first:
                start[name] = _stat({s: float(p[name]) for s, p in first.items()})
    return {"start": start, "rows": rows}


def _baseline_of(row: str) -> str | None:
    """The baseline recipe a row trains (``only_run_10ep`` -> ``only_run``), or None (sft, ppo, Run-then-Walk)."""
    for name in sorted(BASELINES, key=len, reverse=True):  # walk_and_run_mixed before walk_and_run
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


def _budget(summary: Mapping[str, Any], row: str) -> str:
    """A row's budget in epochs: the trained epochs (mean over seeds) where they are recorded."""
    if row == "sft":
        return "0"
    trained = summary.get("extras", {}).get(row, {}).get("trained_epochs")
    if trained:
        return f"{trained['mean']:.2g}"
    return f"{summary['config']['epochs']:g}"


def _kl_cell(summary: Mapping[str, Any], row: str) -> str:
    kl = summary.get("extras", {}).get(row, {}).get("kl_to_sft")
    if not kl:
        return "-"
    return f"{kl['mean']:.3g}" + ("" if kl["ci95"] is None else f" ± {kl['ci95']:.2g}")


def recipes_markdown(summary: Mapping[str, Any]) -> str:
    """recipes.md: the table (mean ± 95 % interval over seeds, each row's budget and final KL to SFT), the change
    from SFT, the paired differences, Walk's term activity, the Fig. 1 reading."""
    config = summary["config"]
    seeds = config["seeds"]
    protocol = config.get("protocol", "equal")
    budget = (
        f"at {config['epochs']:g} epochs each"
        if protocol == "equal"
        else "at the paper's budgets (Only Run 3 epochs, Run-then-Walk 3 + 2, the other baselines 10; scaled by "
        f"{config['epochs']:g} / 5)"
    )
    lines = [
        f"# Recipes on rtw_drive: {config['planner']} planner, {len(seeds)} seeds ({', '.join(map(str, seeds))})",
        "",
        f"{config['suite']} ({config['n_scenes'] or 'all'} scenes), mean x 100 ± the 95 % t-interval over seeds; every "
        f"recipe from the same SFT checkpoint per seed, {budget} of {config['rl_scenes']} train "
        f"scenes x {config['group_size']} plans (protocol {protocol}; learning rate {config['learning_rate']:g}; Walk "
        f"reward {config['walk_reward']}, delta {config['delta']:g} m, eta {config['eta']:g}, KL weight "
        f"{config['beta']:g}{', no re-anchoring' if not config['reanchor'] else ''}"
        f"{'; Run stopped on an EP plateau' if config.get('run_stop') == 'plateau' else ''}). Epochs: the epochs each "
        "row trained (mean over seeds); KL: the final policy's KL to its SFT policy on the curve subset (nats per plan).",
        "",
        "| Method | epochs | " + " | ".join(METRIC_TITLES[m] for m in METRICS) + " | KL to SFT |",
        "|:---|---:|" + "---:|" * len(METRICS) + "---:|",
    ]
    for row, stats in summary["recipes"].items():
        cells = " | ".join(_cell(stats[m]) for m in METRICS)
        lines.append(f"| {_title(row)} | {_budget(summary, row)} | {cells} | {_kl_cell(summary, row)} |")
    if "ppo" in summary["recipes"] and config["planner"] != "gaussian":
        lines += [
            "",
            f"The PPO row starts from the Gaussian planner's SFT checkpoint of each seed (SB3's PPO has no "
            f"{config['planner']} head), not from the SFT row above; it is the same in every planner's table.",
        ]
    for key, heading, label in (
        ("versus_sft", "Each row minus SFT, paired by seed (what training changed):", "minus SFT"),
        (
            "paired",
            "Run-then-Walk minus each row, paired by seed (mean ± 95 % interval of the per-seed differences; an "
            "interval that excludes 0 is a difference larger than the seed-to-seed noise):",
            "Run-then-Walk minus",
        ),
    ):
        if summary.get(key):
            lines += ["", heading, "", f"| {label} | " + " | ".join(METRIC_TITLES[m] for m in METRICS) + " |"]
            lines.append("|:---|" + "---:|" * len(METRICS))
            for row, stats in summary[key].items():
                lines.append(f"| {_title(row)} | " + " | ".join(_cell(stats[m], signed=True) for m in METRICS) + " |")
    lines += _walk_terms_lines(summary.get("walk_terms") or {})
    reach = summary["epochs_to_best_baseline"]
    curve_set = f"curve subset: the first {config['curve_scenes']} {config['suite']} scenes"
    if reach["baseline"] is not None:
        got = reach["run_then_walk_epochs"]
        lines += [
            "",
            f"Fig. 1 reading ({curve_set}; from the first update on): the best baseline that improves on SFT, "
            f"{_title(reach['baseline'])}, ends at PDMS {reach['value']:.1f} after {reach['baseline_epochs']:g} epochs; "
            "Run-then-Walk "
            + (f"reaches it after {got:.2f} epochs." if got is not None else "does not reach it within its budget."),
        ]
    elif "improves_on_sft" in reach:
        improving = reach["improves_on_sft"]
        lines += [
            "",
            f"Fig. 1 reading ({curve_set}): "
            + (
                "no recipe improves on SFT (every curve ends at or below its SFT starting point)."
                if not improving
                else f"no baseline improves on SFT; {', '.join(_title(r) for r in improving)} does."
            ),
        ]
    lines.append("")
    return "\n".join(lines)


def _walk_terms_lines(walk_terms: Mapping[str, Any]) -> list[str]:
    """The d_E distribution of the SFT samples and, per row and stage kind, Walk's term activity per delta."""
    start, rows = walk_terms.get("start") or {}, walk_terms.get("rows") or {}
    if not start:
        return []
    quantiles = " / ".join(f"{start[f'd_E_q{q:g}']['mean']:.1f}" for q in D_E_QUANTILES)
    lines = [
        "",
        f"Walk's terms. The SFT checkpoint's sampled plans (the first rollout of each trial, mean over seeds): d_E "
        f"median / p90 / p99 / max {quantiles} m. Share of plans with k >= 1, of groups in which R_end varies and in "
        "which the gate varies, per endpoint step delta, over every rollout of each row's stages (Run stages are "
        "measured too: what a Walk stage with that delta would see):",
        "",
        "| row | stages | rollouts | "
        + " | ".join(f"k >= 1 @ {d:g} m | R_end varies @ {d:g} m" for d in WALK_TERM_DELTAS)
        + " | gate varies |",
        "|:---|:---|---:|" + "---:|---:|" * len(WALK_TERM_DELTAS) + "---:|",
        "| SFT samples | - | 1 | "
        + " | ".join(
            f"{100 * start[f'endpoint_active@{d:g}']['mean']:.1f} % | {100 * start[f'endpoint_varies@{d:g}']['mean']:.1f} %"
            for d in WALK_TERM_DELTAS
        )
        + f" | {100 * start[f'gate_varies@{WALK_TERM_DELTAS[0]:g}']['mean']:.1f} % |",
    ]
    for row, kinds in rows.items():
        for kind, values in kinds.items():
            cells = " | ".join(
                f"{100 * values[f'endpoint_active@{d:g}']:.1f} % | {100 * values[f'endpoint_varies@{d:g}']:.1f} %"
                for d in WALK_TERM_DELTAS
            )
            gate = 100 * values[f"gate_varies@{WALK_TERM_DELTAS[0]:g}"]
            lines.append(f"| {_title(row)} | {kind} | {values['rollouts']:.0f} | {cells} | {gate:.1f} % |")
    return lines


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
    return save_figure(fig, path, dpi=110)


def plot_recipe_radar(
    summary: Mapping[str, Any], path: str, metrics: Sequence[str] = ("nc", "dac", "ep", "ttc", "comfort")
) -> str:
    """recipes_radar.png, the paper's Fig. 1b: the sub-scores of every row (mean over seeds) on one radar chart,
    each axis scaled from the lowest to the highest row value of that sub-score (the spread is what differs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(summary["recipes"])
    values = np.array([[summary["recipes"][row][m]["mean"] for m in metrics] for row in rows])
    low, high = values.min(axis=0), values.max(axis=0)
    span = np.where(high - low > 1e-9, high - low, 1.0)
    scaled = 0.2 + 0.8 * (values - low) / span
    angles = np.linspace(0.0, 2 * np.pi, len(metrics), endpoint=False)
    fig, ax = plt.subplots(figsize=(6.5, 6.5), subplot_kw={"projection": "polar"})
    for row, radius in zip(rows, scaled, strict=True):
        style = dict(lw=2.5) if row == "run_then_walk" else dict(lw=1.2, ls="--" if row in ("sft", "ppo") else "-")
        ax.plot(np.append(angles, angles[0]), np.append(radius, radius[0]), label=_title(row), **style)
    ax.set_xticks(angles)
    ax.set_xticklabels([f"{METRIC_TITLES.get(m, m)}\n{lo:.1f}-{hi:.1f}" for m, lo, hi in zip(metrics, low, high, strict=True)])
    ax.set_yticks([])
    ax.set_ylim(0, 1.05)
    config = summary["config"]
    ax.set_title(
        f"Sub-scores per recipe ({config['planner']}, lr {config['learning_rate']:g}, {len(config['seeds'])} seeds;\n"
        "each axis from its lowest to its highest row mean)",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="upper right", bbox_to_anchor=(1.35, 1.1))
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
