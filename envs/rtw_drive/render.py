"""Bird's-eye-view rendering of a scene and plans (matplotlib, Agg canvas; no display needed).

The view is in the ego frame at t = 0 with the driving direction pointing up: the horizontal axis is
``-y`` (left of the ego is left in the image) and the vertical axis is ``x``. It draws the drivable
area (road / intersection / car park), lane boundaries and centrelines, crosswalks, the route, lane
connectors with a light coloured by its state at t = 0, every agent's box at t = 0 with its motion
(a line through its 4 s of future states ending in an arrow; static objects have none), the ego box
and its past 1.5 s, the human plan and any labelled plans, with their scores in the legend.
Unlike the observations, a render may show the future: it is for people, not for planners.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import PathPatch, Polygon
from matplotlib.path import Path

from rtw_drive.observation import lane_boundaries
from rtw_drive.scenes.scene import Scene
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH

#: default view (x_min, x_max, y_min, y_max) in metres, ego frame
DEFAULT_EXTENT = (-20.0, 70.0, -35.0, 35.0)
AREA_COLORS = {"road": "#d9d9d9", "intersection": "#c8c8c8", "car_park": "#e8dcc0"}
AGENT_COLORS = {"vehicle": "#4c72b0", "pedestrian": "#dd8452", "cyclist": "#8172b3", "static": "#937860"}
LIGHT_COLORS = {0: "#2ca02c", 1: "#ffbf00", 2: "#d62728", 3: "#7f7f7f"}
PLAN_COLORS = ("#e41a1c", "#377eb8", "#4daf4a", "#984ea3", "#ff7f00", "#a65628", "#f781bf", "#17becf")
HUMAN_COLOR = "#111111"


def _uv(scene: Scene, xy: np.ndarray) -> np.ndarray:
    """World (..., 2) -> plot coordinates (u, v) = (-y_ego, x_ego)."""
    e = scene.world_to_ego(np.asarray(xy, dtype=np.float64)[..., :2])
    return np.stack([-e[..., 1], e[..., 0]], axis=-1)


def _plan_uv(plan: np.ndarray) -> np.ndarray:
    p = np.asarray(plan, dtype=np.float64)
    p = np.vstack([[0.0, 0.0], p[:, :2]])  # start at the ego rear axle
    return np.stack([-p[:, 1], p[:, 0]], axis=-1)


def _ring_path(rings: list[np.ndarray]) -> Path:
    verts, codes = [], []
    for ring in rings:
        ring = np.asarray(ring, dtype=np.float64)
        verts.extend([*ring, ring[0]])
        codes.extend([Path.MOVETO] + [Path.LINETO] * (len(ring) - 1) + [Path.CLOSEPOLY])
    return Path(np.asarray(verts), codes)


def _box_corners(x: float, y: float, h: float, length: float, width: float, centre_offset: float = 0.0) -> np.ndarray:
    c, s = np.cos(h), np.sin(h)
    lon = np.array([1, 1, -1, -1]) * length / 2 + centre_offset
    lat = np.array([1, -1, -1, 1]) * width / 2
    return np.stack([x + c * lon - s * lat, y + s * lon + c * lat], axis=-1)


def auto_extent(
    scene: Scene, plans: Sequence[np.ndarray] | None = None, aspect: float = 1.0
) -> tuple[float, float, float, float]:
    """A view ``(x_min, x_max, y_min, y_max)`` (ego frame) holding the human plan, the plans and 20 m of margin
    ahead, with width / height = ``aspect``."""
    pts = [np.asarray(scene.human_plan)[:, :2], np.zeros((1, 2))]
    pts += [np.asarray(p, dtype=np.float64).reshape(-1, 3)[:, :2] for p in (plans or [])]
    xy = np.concatenate(pts)
    xy = xy[np.isfinite(xy).all(axis=1)]
    x_min = min(-15.0, float(xy[:, 0].min()) - 10.0)
    x_max = max(45.0, float(xy[:, 0].max()) + 20.0)
    half = max(0.5 * aspect * (x_max - x_min), float(np.abs(xy[:, 1]).max()) + 10.0)
    x_max = max(x_max, x_min + 2.0 * half / aspect)
    return x_min, x_max, -half, half


def _score_text(score: Any) -> str:
    if score is None:
        return ""
    if isinstance(score, Mapping):
        parts = [f"{k.upper()} {100 * float(score[k]):.1f}" for k in ("pdms", "epdms") if k in score]
        return " (" + ", ".join(parts) + ")" if parts else ""
    return f" (PDMS {100 * float(score):.1f})"


def draw_scene(ax: Axes, scene: Scene, extent: Sequence[float] = DEFAULT_EXTENT, show_agents_motion: bool = True) -> None:
    """Draw the map, lights, route, agents and the ego of ``scene`` on ``ax`` (ego frame, forward up)."""
    x_min, x_max, y_min, y_max = (float(v) for v in extent)
    ax.set_facecolor("#f4f4f0")
    for area in scene.drivable_areas:
        rings = [_uv(scene, area.exterior)] + [_uv(scene, h) for h in area.holes]
        ax.add_patch(PathPatch(_ring_path(rings), facecolor=AREA_COLORS.get(area.kind, "#d9d9d9"), edgecolor="none", zorder=1))
    for cw in scene.crosswalks:
        ax.add_patch(
            Polygon(_uv(scene, cw), closed=True, facecolor="white", edgecolor="#aaaaaa", hatch="///", lw=0.5, zorder=2)
        )
    light_of = {tl.lane_id: int(tl.states[0]) for tl in scene.traffic_lights}
    for lane in scene.lanes:
        left, right = lane_boundaries(lane)
        for b in (left, right):
            uv = _uv(scene, b)
            ax.plot(uv[:, 0], uv[:, 1], color="white", lw=1.0, zorder=3)
        c = _uv(scene, lane.centerline)
        ax.plot(c[:, 0], c[:, 1], color="#9a9a9a", lw=0.6, ls=(0, (4, 4)), zorder=3)
        if lane.id in light_of:
            ax.plot(c[:, 0], c[:, 1], color=LIGHT_COLORS[light_of[lane.id]], lw=3.0, alpha=0.6, zorder=4)
    for tl in scene.traffic_lights:
        if tl.stop_point is not None:
            p = _uv(scene, tl.stop_point)
            ax.plot(p[0], p[1], "o", color=LIGHT_COLORS[int(tl.states[0])], ms=6, mec="black", mew=0.5, zorder=6)
    route = _uv(scene, scene.route_centerline)
    ax.plot(route[:, 0], route[:, 1], color="#6baed6", lw=5, alpha=0.35, solid_capstyle="round", zorder=4)

    for agent in scene.agents:
        valid = np.asarray(agent.valid, dtype=bool)
        if not valid[0]:
            continue
        st = np.asarray(agent.states)
        color = AGENT_COLORS.get(agent.kind, "#555555")
        corners = _uv(scene, _box_corners(st[0, 0], st[0, 1], st[0, 2], agent.length, agent.width))
        ax.add_patch(Polygon(corners, closed=True, facecolor=color, edgecolor="black", lw=0.5, alpha=0.9, zorder=7))
        if show_agents_motion and agent.kind != "static":
            fut = _uv(scene, st[valid, :2])
            if len(fut) >= 2 and np.linalg.norm(fut[-1] - fut[0]) > 0.5:
                ax.plot(fut[:, 0], fut[:, 1], color=color, lw=1.0, alpha=0.8, zorder=6)
                ax.annotate(
                    "",
                    xy=fut[-1],
                    xytext=fut[-2],
                    arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.0, "mutation_scale": 10},
                    zorder=6,
                )

    past = scene.world_to_ego(np.asarray(scene.ego.past_poses))
    ax.plot(-past[:, 1], past[:, 0], color="#2b8cbe", lw=1.5, ls=":", zorder=8)
    ego = _box_corners(0.0, 0.0, 0.0, EGO_FRONT + EGO_REAR, EGO_WIDTH, centre_offset=0.5 * (EGO_FRONT - EGO_REAR))
    ax.add_patch(
        Polygon(np.stack([-ego[:, 1], ego[:, 0]], axis=-1), closed=True, facecolor="#2b8cbe", edgecolor="black", zorder=9)
    )
    ax.set_xlim(-y_max, -y_min)
    ax.set_ylim(x_min, x_max)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_plans(
    ax: Axes,
    scene: Scene,
    plans: Sequence[np.ndarray] | None = None,
    labels: Sequence[str] | None = None,
    scores: Sequence[Any] | None = None,
    show_human: bool = True,
    human_score: Any = None,
) -> None:
    """Draw the human plan and labelled plans (ego frame, (8, 3) each) with their scores in the legend."""
    if show_human:
        uv = _plan_uv(scene.human_plan)
        ax.plot(uv[:, 0], uv[:, 1], "-o", color=HUMAN_COLOR, lw=2, ms=3, label="Human" + _score_text(human_score), zorder=10)
    plans = [] if plans is None else list(plans)
    labels = [f"Plan {i}" for i in range(len(plans))] if labels is None else list(labels)
    if len(labels) != len(plans):
        raise ValueError(f"labels must have one entry per plan ({len(plans)}), got {len(labels)}")
    if scores is not None and len(scores) != len(plans):
        raise ValueError(f"scores must have one entry per plan ({len(plans)}), got {len(scores)}")
    for i, plan in enumerate(plans):
        p = np.asarray(plan, dtype=np.float64)
        if p.shape != (8, 3):
            raise ValueError(f"plans[{i}] must have shape (8, 3), got {p.shape}")
        uv = _plan_uv(p)
        text = labels[i] + _score_text(None if scores is None else scores[i])
        color = PLAN_COLORS[i % len(PLAN_COLORS)]
        ax.plot(uv[:, 0], uv[:, 1], "-o", color=color, lw=1.8, ms=3, label=text, zorder=11)
    if show_human or plans:
        ax.legend(loc="lower left", fontsize=7, framealpha=0.85)


def _to_array(fig: Figure) -> np.ndarray:
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def render_bev(
    scene: Scene,
    plans: Sequence[np.ndarray] | np.ndarray | None = None,
    labels: Sequence[str] | None = None,
    scores: Sequence[Any] | None = None,
    ax: Axes | None = None,
    show_human: bool = True,
    extent: Sequence[float] | None = DEFAULT_EXTENT,
    human_score: Any = None,
    title: str | None = None,
    figsize: tuple[float, float] = (5.0, 5.0),
    dpi: int = 100,
) -> np.ndarray:
    """Render ``scene`` with plans; return the RGB image ``(H, W, 3)`` uint8 of the figure.

    :param plans: ``(8, 3)`` ego-frame plans (a list, or an array ``(P, 8, 3)`` / ``(8, 3)``)
    :param labels: one legend label per plan (default "Plan i")
    :param scores: one score per plan: a PDMS in [0, 1] or a metrics mapping (PDMS / EPDMS shown x 100)
    :param ax: draw on this axes (its figure is rendered and returned); by default a new figure
    :param show_human: draw the human plan
    :param extent: ``(x_min, x_max, y_min, y_max)`` of the view in metres, ego frame, or None to fit the
        human plan and the plans (:func:`auto_extent`)
    :param human_score: optional score of the human plan for the legend
    """
    if plans is not None and not isinstance(plans, (list, tuple)):
        arr = np.asarray(plans)
        plans = [arr] if arr.ndim == 2 else list(arr)
    if extent is None:
        extent = auto_extent(scene, plans, aspect=figsize[0] / figsize[1])
    if len(tuple(extent)) != 4:
        raise ValueError(f"extent must be (x_min, x_max, y_min, y_max), got {extent!r}")
    own = ax is None
    if own:
        fig = Figure(figsize=figsize, dpi=dpi)
        FigureCanvasAgg(fig)
        ax = fig.add_axes((0, 0, 1, 1) if title is None else (0, 0, 1, 0.93))
    else:
        fig = ax.figure  # type: ignore[assignment]
    draw_scene(ax, scene, extent)
    draw_plans(ax, scene, plans, labels, scores, show_human=show_human, human_score=human_score)
    if title is not None:
        ax.set_title(title, fontsize=9)
    return _to_array(fig)  # type: ignore[arg-type]


def render_panels(
    scene: Scene,
    plans: Mapping[str, np.ndarray],
    scores: Mapping[str, Any] | None = None,
    extent: Sequence[float] | None = None,
    panel_size: float = 4.0,
    ncols: int | None = None,
    dpi: int = 100,
    return_figure: bool = False,
) -> np.ndarray | Figure:
    """Side-by-side panels of one scene, one per labelled plan (e.g. ``{"Human": h, "SFT": p, "Run": q}``).

    Each panel shows the scene, the human plan (thin, for reference) and its own plan with its score.
    A panel labelled "Human" shows the human plan alone.

    :param scores: per label a PDMS in [0, 1] or a metrics mapping
    :param extent: the view of every panel (default: fitted to all the plans, :func:`auto_extent`)
    :param panel_size: panel width in inches (height 1.3 x that)
    :param return_figure: return the matplotlib ``Figure`` instead of the RGB array
    """
    if not plans:
        raise ValueError("plans must be a non-empty mapping label -> (8, 3) plan")
    labels = list(plans)
    n = len(labels)
    ncols = n if ncols is None else max(1, int(ncols))
    nrows = int(np.ceil(n / ncols))
    if extent is None:
        extent = auto_extent(scene, list(plans.values()), aspect=1.0 / 1.3)
    fig = Figure(figsize=(panel_size * ncols, 1.3 * panel_size * nrows + 0.3), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for k, label in enumerate(labels):
        ax = axes[k // ncols][k % ncols]
        score = None if scores is None else scores.get(label)
        draw_scene(ax, scene, extent)
        if label.lower() == "human":
            draw_plans(ax, scene, None, show_human=True, human_score=score)
        else:
            draw_plans(ax, scene, [plans[label]], [label], None if score is None else [score], show_human=True)
        ax.set_title(label + _score_text(score), fontsize=10)
    for k in range(n, nrows * ncols):
        axes[k // ncols][k % ncols].set_axis_off()
    fig.suptitle(scene.scene_id, fontsize=9)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.96))
    if return_figure:
        return fig
    return _to_array(fig)
