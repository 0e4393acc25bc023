"""A recipe table per value of one option (``sb3-rtw recipes --learning-rate 1e-6 1e-5 1e-4``, ``--delta 2.5 5 10``).

:func:`run_sweep` runs :func:`~sb3_rtw.experiments.recipe_table.report.run_recipes` once per value, in
``<out>/<option>_<value>/``, every table from the same SFT checkpoints (an SFT trial does not depend on the swept
option: the first table's SFT folders are copied into the others, where :func:`run_trials` reuses them), then writes
``sweep.md`` (PDMS per row and value, each row's change from SFT, Run-then-Walk's paired difference with each row,
and the values at which Only Run loses PDMS to SFT with the ordering of the rows there), ``sweep.json`` and
``sweep.png`` (PDMS against the value per row, log x for the learning rate).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_rtw.experiments.common import save_figure
from sb3_rtw.experiments.recipe_table.config import RecipesConfig, sft_path
from sb3_rtw.experiments.recipe_table.report import _title, run_recipes, write_outputs

#: the options a sweep may vary (the fields of :class:`RecipesConfig` that leave the SFT checkpoints unchanged)
SWEEP_OPTIONS = ("learning_rate", "delta")


def _folder(option: str, value: float) -> str:
    return f"{option}_{value:g}"


def run_sweep(
    config: RecipesConfig,
    option: str,
    values: Sequence[float],
    executor: Any = None,
    progress_bar: bool = True,
    verbose: int = 1,
) -> dict[str, Any]:
    """One recipe table per value of ``option``, from shared SFT checkpoints, and the sweep's summary.

    :param config: the comparison (its ``option`` is replaced by each value, its ``out`` holds the sweep)
    :param option: a name of :data:`SWEEP_OPTIONS`
    :param values: the values, at least two, distinct
    :param executor: see :func:`~sb3_rtw.experiments.recipe_table.trials.run_trials`
    :param progress_bar: progress bars
    :param verbose: print each table and the sweep's
    :return: ``{"option", "values", "tables": {value: summary}, "paths"}``
    """
    if option not in SWEEP_OPTIONS:
        raise ValueError(f"option must be one of {SWEEP_OPTIONS}, got {option!r}")
    values = [float(v) for v in values]
    if len(values) < 2 or len(set(values)) != len(values):
        raise ValueError(f"a sweep over {option} needs at least two distinct values, got {values}")
    configs = [dataclasses.replace(config, **{option: v, "out": os.path.join(config.out, _folder(option, v))}) for v in values]
    tables: dict[str, Any] = {}
    for i, cfg in enumerate(configs):
        if i > 0:
            for seed in cfg.seeds:
                source, target = os.path.dirname(sft_path(configs[0], seed)), os.path.dirname(sft_path(cfg, seed))
                if os.path.isdir(source) and not os.path.exists(target):
                    shutil.copytree(source, target)
        summary = run_recipes(cfg, executor=executor, progress_bar=progress_bar, verbose=verbose)
        tables[f"{values[i]:g}"] = {k: v for k, v in summary.items() if k not in ("curves", "curve_changes")}
    result = {"option": option, "values": values, "tables": tables, "config": config.to_dict()}
    paths = {
        "json": os.path.join(config.out, "sweep.json"),
        "markdown": os.path.join(config.out, "sweep.md"),
        "figure": os.path.join(config.out, "sweep.png"),
    }
    write_outputs(paths, result, sweep_markdown(result), {"figure": plot_sweep}, verbose)
    return {**result, "paths": paths}


def _cell(stat: Mapping[str, Any] | None, signed: bool = False) -> str:
    if not stat:
        return "-"
    text = ("{:+.1f}" if signed else "{:.1f}").format(stat["mean"])
    return text if stat["ci95"] is None else f"{text} ± {stat['ci95']:.1f}"


def regime_reading(result: Mapping[str, Any], metric: str = "pdms") -> list[dict[str, Any]]:
    """Per value at which Only Run ends below SFT (the mean of its paired change is negative): the value, Only Run's
    change from SFT, whether its interval excludes 0, and the rows ordered by mean ``metric`` (highest first)."""
    out = []
    for value, table in sorted(result["tables"].items(), key=lambda item: float(item[0])):
        change = table.get("versus_sft", {}).get("only_run", {}).get(metric)
        if change is None or not change["mean"] < 0:
            continue
        ci = change["ci95"]
        order = sorted(table["recipes"], key=lambda row: -table["recipes"][row][metric]["mean"])
        out.append(
            {
                "value": value,
                "only_run_minus_sft": change,
                "significant": ci is not None and change["mean"] + ci < 0,
                "order": [(row, table["recipes"][row][metric]["mean"]) for row in order],
            }
        )
    return out


def sweep_markdown(result: Mapping[str, Any]) -> str:
    """sweep.md: PDMS and EPDMS per row and value, each row minus SFT, Run-then-Walk minus each row, the regime."""
    option, tables = result["option"], result["tables"]
    config = result["config"]
    values = sorted(tables, key=float)  # the tables ran in the order given; shown in increasing order
    rows: list[str] = []
    for table in tables.values():
        rows += [row for row in table["recipes"] if row not in rows]
    head = f"| row | {' | '.join(f'{option} {v}' for v in values)} |"
    rule = "|:---|" + "---:|" * len(values)
    lines = [
        f"# Sweep over {option}: {config['planner']} planner, seeds {', '.join(map(str, config['seeds']))}",
        "",
        f"{config['suite']} ({config['n_scenes'] or 'all'} scenes), mean x 100 ± the 95 % t-interval over seeds, protocol "
        f"{config.get('protocol', 'equal')}; one recipe table per value (`{option}_<value>/recipes.md`), all from the "
        "same SFT checkpoints.",
    ]
    for metric, name in (("pdms", "PDMS"), ("epdms", "EPDMS")):
        lines += ["", f"{name}:", "", head, rule]
        for row in rows:
            cells = [_cell(tables[v]["recipes"].get(row, {}).get(metric)) for v in values]
            lines.append(f"| {_title(row)} | {' | '.join(cells)} |")
    for key, heading in (
        ("versus_sft", "Each row minus SFT (paired by seed): PDMS / EP / NC"),
        ("paired", "Run-then-Walk minus each row (paired by seed): PDMS"),
    ):
        lines += ["", heading + ":", "", head, rule]
        for row in rows:
            cells = []
            for v in values:
                stats = tables[v].get(key, {}).get(row)
                if not stats:
                    cells.append("-")
                elif key == "versus_sft":
                    cells.append(" / ".join(_cell(stats[m], signed=True) for m in ("pdms", "ep", "nc")))
                else:
                    cells.append(_cell(stats["pdms"], signed=True))
            if any(c != "-" for c in cells):
                lines.append(f"| {_title(row)} | {' | '.join(cells)} |")
    lines += ["", "KL to SFT at the end (nats per plan, mean over seeds):", "", head, rule]
    for row in rows:
        cells = []
        for v in values:
            kl = tables[v].get("extras", {}).get(row, {}).get("kl_to_sft")
            cells.append("-" if not kl else f"{kl['mean']:.3g}")
        if any(c != "-" for c in cells):
            lines.append(f"| {_title(row)} | {' | '.join(cells)} |")
    regime = regime_reading(result)
    lines.append("")
    if not regime:
        lines.append(f"Only Run does not end below SFT in PDMS at any {option} of this sweep.")
    lines += [regime_sentence(option, entry) for entry in regime]
    lines.append("")
    return "\n".join(lines)


def regime_sentence(option: str, entry: Mapping[str, Any]) -> str:
    """One entry of :func:`regime_reading` in words: a loss to SFT only where its interval excludes 0."""
    change = _cell(entry["only_run_minus_sft"], signed=True)
    order = " > ".join(f"{_title(row)} {value:.1f}" for row, value in entry["order"])
    if entry["significant"]:
        head = f"At {option} {entry['value']} Only Run loses PDMS to SFT ({change}), the paper's regime"
    elif entry["only_run_minus_sft"]["ci95"] is None:
        head = f"At {option} {entry['value']} Only Run ends below SFT on the one seed ({change})"
    else:
        head = (
            f"At {option} {entry['value']} Only Run's PDMS change from SFT is {change}, an interval including 0 "
            "(no loss beyond the seed noise)"
        )
    return f"{head}; the rows by mean PDMS: {order}."


def plot_sweep(result: Mapping[str, Any], path: str, metric: str = "pdms") -> str:
    """sweep.png: ``metric`` against the swept value per row (mean and 95 % interval over seeds, each seed's value
    as a cross; log x for the learning rate; the y axis spans the seeds' values)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    option = result["option"]
    tables = {v: result["tables"][v] for v in sorted(result["tables"], key=float)}
    x = np.array([float(v) for v in tables])
    rows: list[str] = []
    for table in tables.values():
        rows += [row for row in table["recipes"] if row not in rows]
    fig, ax = plt.subplots(figsize=(7.5, 5))
    seen: list[float] = []
    for i, row in enumerate(rows):
        stats = [tables[v]["recipes"].get(row, {}).get(metric) for v in tables]
        mean = np.array([np.nan if s is None else s["mean"] for s in stats])
        ci = np.array([0.0 if s is None or s["ci95"] is None else s["ci95"] for s in stats])
        shift = x * (1 + 0.04 * (i - len(rows) / 2)) if option == "learning_rate" else x + 0.04 * (i - len(rows) / 2)
        style = dict(lw=2.5) if row == "run_then_walk" else dict(lw=1.2, ls="--" if row in ("sft", "ppo") else "-")
        line = ax.errorbar(shift, mean, yerr=ci, marker="o", ms=4, capsize=3, label=_title(row), **style)
        for xi, s in zip(shift, stats, strict=True):  # the seeds themselves (two seeds make a wide t-interval)
            if s is not None:
                values = list(s["per_seed"].values())
                seen += values
                ax.plot([xi] * len(values), values, "x", ms=4, color=line[0].get_color(), alpha=0.7)
    if seen:  # the axis follows the seeds' values, not the intervals (which a few seeds make very wide)
        ax.set_ylim(min(seen) - 2.0, min(100.5, max(seen) + 2.0))
    if option == "learning_rate":
        ax.set_xscale("log")
    ax.set_xlabel(option.replace("_", " ") + (" (m)" if option == "delta" else ""))
    ax.set_ylabel(f"{metric.upper()} (x 100)")
    config = result["config"]
    ax.set_title(
        f"{config['planner']} planner, {config['suite']} ({config['n_scenes'] or 'all'} scenes), seeds "
        f"{', '.join(map(str, config['seeds']))}: mean ± 95 % interval (clipped), x: each seed",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


__all__ = ["SWEEP_OPTIONS", "plot_sweep", "regime_reading", "run_sweep", "sweep_markdown"]
