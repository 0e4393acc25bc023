"""Tables and figures of a Run-then-Walk run: NAVSIM-format tables, stage evolution, BEV panels, plan images.

Matplotlib is used with the non-interactive Agg backend; every figure function writes a PNG and returns its path.
:func:`driving_plan_renderer` makes the ``render_fn`` of :class:`sb3_rtw.tb.PlanImageCallback` that draws
sampled plans on rtw_drive bird's-eye views.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from sb3_rtw.experiments.common import save_figure

#: the PDMS table's columns (NAVSIM v1), then EPDMS (NAVSIM v2, human filter on)
TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("nc", "NC"),
    ("dac", "DAC"),
    ("ep", "EP"),
    ("ttc", "TTC"),
    ("comfort", "C"),
    ("pdms", "PDMS"),
    ("epdms", "EPDMS"),
)

#: the stage-evolution figure's sub-metrics, as in the paper's figure
EVOLUTION_METRICS: tuple[tuple[str, str], ...] = (("ep", "EP"), ("nc", "NC"), ("dac", "DAC"), ("ttc", "TTC"), ("pdms", "PDMS"))

#: background colours of the stages in the evolution figure
STAGE_COLOURS = {"sft": "#dddddd", "run": "#fde0c5", "walk": "#cfe8d5"}


def markdown_table(
    rows: Mapping[str, Mapping[str, float]],
    columns: Sequence[tuple[str, str]] = TABLE_COLUMNS,
    digits: int = 1,
    bold_best: bool = False,
) -> str:
    """A markdown table: one row per planner, columns ``(metric key, header)``, values as given (mean x 100).

    :param rows: planner name -> metrics mapping
    :param columns: ``(key, header)`` pairs; a missing key shows as ``-``
    :param digits: decimals
    :param bold_best: bold the best value of each column among rows other than ``Human``
    """
    headers = ["Method", *[h for _, h in columns]]
    best: dict[str, float] = {}
    if bold_best:
        for key, _ in columns:
            values = [float(m[key]) for name, m in rows.items() if name != "Human" and key in m]
            if values:
                best[key] = max(values)
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join([":---"] + [" ---: "] * len(columns)) + "|"]
    for name, metrics in rows.items():
        cells = [name]
        for key, _ in columns:
            if key not in metrics or metrics[key] is None or not np.isfinite(float(metrics[key])):
                cells.append("-")
                continue
            text = f"{float(metrics[key]):.{digits}f}"
            if bold_best and name != "Human" and np.isclose(float(metrics[key]), best.get(key, np.nan)):
                text = f"**{text}**"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _stage_spans(history: Sequence[Mapping[str, Any]], x: np.ndarray) -> list[tuple[str, float, float]]:
    """Contiguous (stage, x_start, x_end) spans from the records' ``stage`` field."""
    spans: list[tuple[str, float, float]] = []
    for i, record in enumerate(history):
        stage = record.get("stage") or "sft"
        if spans and spans[-1][0] == stage:
            spans[-1] = (stage, spans[-1][1], float(x[i]))
        else:
            start = float(x[i - 1]) if i > 0 else float(x[i])
            spans.append((stage, start, float(x[i])))
    return spans


def plot_stage_evolution(
    history: Sequence[Mapping[str, Any]],
    path: str,
    metrics: Sequence[tuple[str, str]] = EVOLUTION_METRICS,
    transitions: Sequence[tuple[str, float]] | None = None,
    title: str | None = None,
) -> str:
    """Sub-metrics against training epochs with the stages shaded (the paper's evolution figure).

    :param history: records with ``epoch`` (or ``timesteps``), ``stage`` and the metric keys
        (as :attr:`sb3_rtw.tb.PeriodicEvalCallback.history`); values are plotted as given
    :param path: PNG path
    :param metrics: ``(key, label)`` of the panels, one panel per metric
    :param transitions: optional ``(stage name, epoch)`` of each stage start; when given they define the
        shaded spans, otherwise the records' ``stage`` fields do
    :param title: figure title
    :return: ``path``
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not history:
        raise ValueError("history: need at least one evaluation record")
    use_epoch = all(r.get("epoch") is not None for r in history)
    x = np.array([r["epoch"] if use_epoch else r["timesteps"] for r in history], dtype=np.float64)
    if transitions:
        ends = [float(t) for _, t in transitions[1:]] + [float(x.max())]
        spans = [(name, float(start), end) for (name, start), end in zip(transitions, ends, strict=True)]
    else:
        spans = _stage_spans(history, x)

    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 3.0), sharex=True, squeeze=False)
    for ax, (key, label) in zip(axes[0], metrics, strict=True):
        for stage, start, end in spans:
            if end > start:
                ax.axvspan(start, end, color=STAGE_COLOURS.get(stage.lower(), "#e8e8f8"), alpha=0.8, lw=0)
        y = np.array([r.get(key, np.nan) for r in history], dtype=np.float64)
        ax.plot(x, y, "-o", color="#1f4e79", ms=3, lw=1.5)
        ax.set_title(label)
        ax.set_xlabel("epoch" if use_epoch else "timesteps")
        ax.grid(alpha=0.3)
        finite = y[np.isfinite(y)]
        if finite.size:
            pad = max(1.0, 0.15 * float(finite.max() - finite.min()))
            ax.set_ylim(float(finite.min()) - pad, min(100.5, float(finite.max()) + pad))
    handles = []
    seen = set()
    for stage, _, _ in spans:
        if stage not in seen:
            seen.add(stage)
            handles.append(
                matplotlib.patches.Patch(color=STAGE_COLOURS.get(stage.lower(), "#e8e8f8"), label=stage.capitalize())
            )
    fig.legend(handles=handles, loc="upper right", ncol=len(handles), frameon=False)
    if title:
        fig.suptitle(title, x=0.01, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    return save_figure(fig, path, dpi=120)


def _score_caption(name: str, scores: Mapping[str, float] | None) -> str:
    if not scores:
        return name
    parts = [f"PDMS {100 * float(scores['pdms']):.1f}"] if "pdms" in scores else []
    parts += [
        f"{h} {float(scores[k]):.2g}" for k, h in (("nc", "NC"), ("dac", "DAC"), ("ep", "EP"), ("ttc", "TTC")) if k in scores
    ]
    return f"{name}\n" + "  ".join(parts)


def _draw_rtw_panel(ax: Any, scene: Any, plan: np.ndarray, label: str) -> None:
    """Draw one rtw_drive scene with one labelled plan (and the human plan for reference) on ``ax``."""
    from rtw_drive.render import draw_plans, draw_scene

    draw_scene(ax, scene)
    draw_plans(ax, scene, [plan], [label], show_human=label.lower() != "human")


def plot_bev_panels(
    scenes: Sequence[Any],
    plans: Mapping[str, np.ndarray],
    scores: Mapping[str, Mapping[str, np.ndarray]] | None,
    path: str,
    draw_fn: Callable[[Any, Any, np.ndarray, str], None] | None = None,
    scene_labels: Sequence[str] | None = None,
) -> str:
    """A grid of bird's-eye panels: one row per scene, one column per planner, each captioned with its scores.

    :param scenes: rtw_drive scenes (or anything ``draw_fn`` draws)
    :param plans: planner name -> plans ``(n_scenes, 8, 3)`` (ego frame)
    :param scores: planner name -> metrics mapping of arrays ``(n_scenes,)`` (sub-scores in [0, 1]), or None
    :param path: PNG path
    :param draw_fn: ``draw_fn(ax, scene, plan, label)`` draws one panel; default: rtw_drive's BEV renderer
        (the scene, the human plan in black for reference and the labelled plan)
    :param scene_labels: optional row labels
    :return: ``path``
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    draw_fn = draw_fn or _draw_rtw_panel
    names = list(plans)
    n_rows, n_cols = len(scenes), len(names)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(3.6 * n_cols, 3.9 * n_rows), squeeze=False)
    for i, scene in enumerate(scenes):
        for j, name in enumerate(names):
            ax = axes[i][j]
            draw_fn(ax, scene, np.asarray(plans[name][i]), name)
            ax.set_xticks([])
            ax.set_yticks([])
            row_scores = None
            if scores is not None and name in scores:
                row_scores = {k: float(np.asarray(v)[i]) for k, v in scores[name].items() if np.ndim(v) >= 1}
            ax.set_title(_score_caption(name, row_scores), fontsize=8)
            if j == 0 and scene_labels is not None:
                ax.set_ylabel(scene_labels[i], fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)


def driving_plan_renderer(
    scenes: Sequence[Any], observations: np.ndarray | dict[str, np.ndarray], n_samples: int = 8
) -> Callable[[Any], np.ndarray]:
    """A ``render_fn`` for :class:`sb3_rtw.tb.PlanImageCallback` that draws sampled plans on rtw_drive BEV images.

    For each scene, ``n_samples`` stochastic plans and the deterministic plan are drawn with
    ``rtw_drive.render_bev`` (with the human plan); the scenes are tiled side by side.

    :param scenes: rtw_drive scenes
    :param observations: their observations (first axis = scene)
    :param n_samples: stochastic plans per scene
    """
    import rtw_drive
    import torch as th

    scenes = list(scenes)

    def render(model: Any) -> np.ndarray:
        policy = model.policy
        policy.set_training_mode(False)
        tiles = []
        for i, scene in enumerate(scenes):
            obs_i = (
                {k: v[i : i + 1] for k, v in observations.items()}
                if isinstance(observations, dict)
                else observations[i : i + 1]
            )
            obs_t, _ = policy.obs_to_tensor(obs_i)
            if isinstance(obs_t, dict):
                obs_t = {k: v.repeat(n_samples, *([1] * (v.ndim - 1))) for k, v in obs_t.items()}
            else:
                obs_t = obs_t.repeat(n_samples, *([1] * (obs_t.ndim - 1)))
            with th.no_grad():
                _, sampled, _ = policy.sample(obs_t, deterministic=False)
                _, mode, _ = policy.sample(
                    obs_t[:1] if not isinstance(obs_t, dict) else {k: v[:1] for k, v in obs_t.items()}, True
                )
            sampled = sampled.cpu().numpy().reshape(n_samples, -1, 3)
            plans = [*sampled, mode.cpu().numpy().reshape(-1, 3)]
            labels = [f"sample {j}" for j in range(n_samples)] + ["mode"]
            tiles.append(np.asarray(rtw_drive.render_bev(scene, plans=plans, labels=labels))[..., :3])
        height = max(t.shape[0] for t in tiles)
        tiles = [np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0)), constant_values=255) for t in tiles]
        return np.concatenate(tiles, axis=1).astype(np.uint8)

    return render
