"""NAVSIM-style evaluation tables of a planner on a split (or any list of scenes).

:func:`evaluate` runs a planner once per scene (deterministically for an SB3 model) and returns an
:class:`EvalResult` with three tables, each with a row for the planner, for the human trajectory
("Human") and for a constant-velocity planner ("Constant velocity": keeps the current speed and
heading, as in NAVSIM's tables):

- PDMS table (NAVSIM v1.1): NC DAC EP TTC C PDMS, the mean over scenes x 100;
- EPDMS table (NAVSIM v2): NC DAC DDC TLC EP TTC LK HC EC EPDMS, mean x 100, **with the human filter
  on** (docs/scoring.md section 5: a sub-score the human gets exactly 0 on counts as 1 for every row, and
  EPDMS is recomputed from the filtered sub-scores);
- open-loop table (nuScenes style, docs/scoring.md section 6): L2 (m) at 1 / 2 / 3 s and collision rate (%)
  at 1 / 2 / 3 s of the untracked plan footprint against the agents' boxes, each in the two named
  conventions "uniad" (the value at that time) and "stp3" (the mean over the 0.5 s waypoints up to that
  time), with their averages. Scene waypoints where the human footprint itself overlaps an agent are
  left out of the collision rates of every row.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rtw_drive.env import ON_INVALID, check_plans, get_store, score_plans
from rtw_drive.observation import OBS_LAYOUT, OBS_SCALE
from rtw_drive.scenes.scene import N_PLAN, PLAN_DT, PLAN_STEP, Scene
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH

PDMS_COLUMNS = ("nc", "dac", "ep", "ttc", "comfort", "pdms")
EPDMS_COLUMNS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "epdms")
#: sub-scores the human filter applies to (docs/scoring.md section 5)
FILTERED_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")
CONVENTIONS = ("uniad", "stp3")
HORIZONS = (1, 2, 3)
#: e.g. "l2_1s_uniad", "collision_3s_stp3", "l2_avg_uniad" (the mean of the 1, 2 and 3 s values)
OPEN_LOOP_COLUMNS = tuple(
    f"{m}_{h}_{c}" for c in CONVENTIONS for m in ("l2", "collision") for h in (*(f"{h}s" for h in HORIZONS), "avg")
)
HEADERS = {
    "nc": "NC",
    "dac": "DAC",
    "ddc": "DDC",
    "tlc": "TLC",
    "ep": "EP",
    "ttc": "TTC",
    "comfort": "C",
    "lk": "LK",
    "hc": "HC",
    "ec": "EC",
    "pdms": "PDMS",
    "epdms": "EPDMS",
}
HUMAN, CONSTANT_VELOCITY = "Human", "Constant velocity"

Planner = Callable[[Any], np.ndarray]


# ---------------------------------------------------------------------------------------- planners
def constant_velocity_plans(speeds: np.ndarray) -> np.ndarray:
    """(N, 8, 3) plans keeping each ego's current speed and heading: straight ahead at ``speeds`` (N,)."""
    t = np.arange(1, N_PLAN + 1) * PLAN_DT
    plans = np.zeros((len(speeds), N_PLAN, 3), dtype=np.float32)
    plans[:, :, 0] = np.asarray(speeds, dtype=np.float32)[:, None] * t[None]
    return plans


def constant_velocity_planner(obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
    """The constant-velocity planner on a batch of vector observations ``(N, OBS_DIM)`` (or dict obs)."""
    vec = obs["vector"] if isinstance(obs, dict) else obs
    vec = np.atleast_2d(np.asarray(vec, dtype=np.float32))
    i = OBS_LAYOUT["ego_dynamics"].start
    return constant_velocity_plans(vec[:, i] * OBS_SCALE[i])


def human_plans(scenes: Sequence[Scene]) -> np.ndarray:
    """The human trajectories of ``scenes`` as plans (N, 8, 3) (needs the scenes: no observation holds them)."""
    return np.stack([s.human_plan for s in scenes]).astype(np.float64)


def _is_sb3_model(planner: Any) -> bool:
    """An SB3 model or a bare SB3 policy (``BasePolicy.load(path)``): ``predict(obs, deterministic=True)``."""
    if hasattr(planner, "predict") and hasattr(planner, "policy"):
        return True
    return hasattr(planner, "predict") and hasattr(planner, "observation_space") and hasattr(planner, "action_space")


def _obs_kind_of(planner: Any, default: str) -> str:
    if not _is_sb3_model(planner):
        return default
    from gymnasium import spaces

    space = planner.observation_space
    if isinstance(space, spaces.Dict):
        return "dict"
    return "bev" if len(space.shape) == 3 else "vector"


def run_planner(planner: Any, obs: Any) -> np.ndarray:
    """Plans ``(N, 8, 3)`` of a callable or an SB3 model (``predict(obs, deterministic=True)``) on a batch."""
    out = planner.predict(obs, deterministic=True)[0] if _is_sb3_model(planner) else planner(obs)
    if hasattr(out, "detach"):
        out = out.detach().cpu().numpy()
    out = np.asarray(out, dtype=np.float64)
    n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
    if out.shape == (n, N_PLAN * 3):
        out = out.reshape(n, N_PLAN, 3)
    if out.shape != (n, N_PLAN, 3):
        raise ValueError(f"the planner must return plans of shape ({n}, {N_PLAN}, 3) for {n} observations, got {out.shape}")
    return out


# ------------------------------------------------------------------------------- open-loop geometry
def _box_corners(x: np.ndarray, y: np.ndarray, h: np.ndarray, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    """Corners (..., 4, 2) of boxes with centre (x, y), heading h and corner offsets lon (..., 4), lat (..., 4)."""
    c, s = np.cos(h)[..., None], np.sin(h)[..., None]
    return np.stack([x[..., None] + c * lon - s * lat, y[..., None] + s * lon + c * lat], axis=-1)


def _sat_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether convex quads a (..., 4, 2) and b (..., 4, 2) overlap (separating axis test, touching counts)."""
    axes = np.concatenate([np.diff(a[..., :3, :], axis=-2), np.diff(b[..., :3, :], axis=-2)], axis=-2)  # (..., 4, 2)
    normals = np.stack([-axes[..., 1], axes[..., 0]], axis=-1)
    pa = np.einsum("...kd,...jd->...kj", normals, a)  # (..., 4 axes, 4 corners)
    pb = np.einsum("...kd,...jd->...kj", normals, b)
    separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    return ~separated.any(-1)


def waypoint_collisions(scene: Scene, plans: np.ndarray) -> np.ndarray:
    """(P, 8) bool: plan footprint (untracked, at each 0.5 s waypoint) overlaps an agent box at that time."""
    plans = np.asarray(plans, dtype=np.float64)
    out = np.zeros(plans.shape[:2], dtype=bool)
    steps = np.arange(1, N_PLAN + 1) * PLAN_STEP
    agents = [a for a in scene.agents if np.asarray(a.valid)[steps].any()]
    if not agents:
        return out
    st = np.stack([np.asarray(a.states)[steps] for a in agents])  # (A, 8, 4)
    valid = np.stack([np.asarray(a.valid, dtype=bool)[steps] for a in agents])  # (A, 8)
    half_l = np.array([a.length / 2 for a in agents])[:, None, None] * np.array([1, 1, -1, -1])
    half_w = np.array([a.width / 2 for a in agents])[:, None, None] * np.array([1, -1, -1, 1])
    agent_boxes = _box_corners(st[..., 0], st[..., 1], st[..., 2], half_l, half_w)  # (A, 8, 4, 2)
    world = scene.plan_to_world(plans)  # (P, 8, 3)
    lon = np.array([EGO_FRONT, EGO_FRONT, -EGO_REAR, -EGO_REAR])
    lat = np.array([1, -1, -1, 1]) * EGO_WIDTH / 2
    ego_boxes = _box_corners(world[..., 0], world[..., 1], world[..., 2], lon, lat)  # (P, 8, 4, 2)
    hit = _sat_overlap(ego_boxes[:, None], agent_boxes[None])  # (P, A, 8)
    return (hit & valid[None]).any(axis=1)


def open_loop_metrics(scenes: Sequence[Scene], plans: np.ndarray, human_collides: np.ndarray) -> dict[str, np.ndarray]:
    """Per-scene L2 (m) and collision indicators in both conventions.

    :param plans: (S, 8, 3) one plan per scene
    :param human_collides: (S, 8) bool, waypoints where the human collides (left out: NaN)
    :return: keys of :data:`OPEN_LOOP_COLUMNS` (without the averages), each (S,); collision entries are
        NaN where every waypoint they cover is left out
    """
    human = human_plans(scenes).astype(np.float64)
    err = np.linalg.norm(np.asarray(plans, dtype=np.float64)[..., :2] - human[..., :2], axis=-1)  # (S, 8)
    col = np.stack([waypoint_collisions(s, p[None])[0] for s, p in zip(scenes, plans, strict=True)]).astype(np.float64)
    col[human_collides] = np.nan
    out: dict[str, np.ndarray] = {}
    for h in HORIZONS:
        k = round(h / PLAN_DT)  # waypoints up to h seconds
        out[f"l2_{h}s_uniad"] = err[:, k - 1]
        out[f"l2_{h}s_stp3"] = err[:, :k].mean(axis=1)
        out[f"collision_{h}s_uniad"] = col[:, k - 1]
        with np.errstate(invalid="ignore"):
            valid = ~np.isnan(col[:, :k])
            cnt = valid.sum(axis=1)
            out[f"collision_{h}s_stp3"] = np.where(cnt > 0, np.nansum(col[:, :k], axis=1) / np.maximum(cnt, 1), np.nan)
    return out


# -------------------------------------------------------------------------------------- result
def human_filter(
    metrics: dict[str, np.ndarray], human: dict[str, np.ndarray], ec_available: np.ndarray | float = 1.0
) -> dict[str, np.ndarray]:
    """Apply NAVSIM v2's human filter: sub-scores the human gets exactly 0 on become 1; EPDMS recomputed (EC's weight
    0 where ``ec_available`` is 0, docs/scoring.md section 5)."""
    out = {k: np.where(human[k] == 0.0, 1.0, metrics[k]) for k in FILTERED_KEYS}
    mult = out["nc"] * out["dac"] * out["ddc"] * out["tlc"]
    w_ec = 2.0 * np.asarray(ec_available, dtype=np.float64)
    out["epdms"] = mult * (5 * out["ep"] + 5 * out["ttc"] + 2 * out["lk"] + 2 * out["hc"] + w_ec * out["ec"]) / (14.0 + w_ec)
    return out


@dataclass
class EvalResult:
    """Tables and per-scene values of one evaluation.

    :ivar rows: row name -> flat dict of table columns (scores as mean x 100, L2 in metres, collision in %):
        the scorer's aggregates as they come (``pdms``; ``epdms``, which the scorer computes with the human
        filter on; ``epdms_unfiltered``), the sub-scores, ``"<key>_filtered"`` for the EPDMS table's
        human-filtered sub-scores and EPDMS, ``endpoint_l1`` (m) and the open-loop columns
    :ivar per_scene: row name -> per-scene arrays (S,): every raw metric of the scorer (in [0, 1]),
        ``"<key>_filtered"`` for the human-filtered EPDMS sub-scores and EPDMS, and the open-loop values
    :ivar scene_ids: the evaluated scenes' ids
    :ivar seeds: their query seeds
    :ivar suite: the split (None for custom scenes)
    """

    rows: dict[str, dict[str, float]]
    per_scene: dict[str, dict[str, np.ndarray]]
    scene_ids: list[str]
    seeds: np.ndarray
    suite: str | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def n_scenes(self) -> int:
        return len(self.scene_ids)

    def table(self, name: str, rows: Sequence[str] | None = None) -> dict[str, dict[str, float]]:
        """One table ("pdms", "epdms" or "open_loop") as row -> column -> value."""
        cols = {"pdms": PDMS_COLUMNS, "epdms": EPDMS_COLUMNS, "open_loop": OPEN_LOOP_COLUMNS}
        if name not in cols:
            raise ValueError(f"name must be one of {list(cols)}, got {name!r}")
        rows = list(self.rows) if rows is None else list(rows)
        return {r: {c: self.rows[r][_key(name, c)] for c in cols[name]} for r in rows}

    def merge(self, *others: EvalResult) -> EvalResult:
        """A result with this result's rows followed by the other results' rows not yet present (same scenes)."""
        rows, per_scene = dict(self.rows), dict(self.per_scene)
        for other in others:
            if list(other.scene_ids) != list(self.scene_ids):
                raise ValueError("can only merge results on the same scenes")
            for name, row in other.rows.items():
                if name not in rows:
                    rows[name], per_scene[name] = row, other.per_scene[name]
        return EvalResult(rows, per_scene, list(self.scene_ids), self.seeds, self.suite, list(self.notes))

    def to_markdown(self, rows: Sequence[str] | None = None) -> str:
        """The three tables as GitHub markdown."""
        rows = list(self.rows) if rows is None else list(rows)
        where = f"{self.suite}, " if self.suite else ""
        lines = [f"PDMS ({where}{self.n_scenes} scenes, mean x 100)", ""]
        lines += _md_table(
            ["Planner", *[HEADERS[c] for c in PDMS_COLUMNS]], [[r, *self.table("pdms", [r])[r].values()] for r in rows]
        )
        lines += ["", f"EPDMS ({where}{self.n_scenes} scenes, mean x 100, human filter on)", ""]
        lines += _md_table(
            ["Planner", *[HEADERS[c] for c in EPDMS_COLUMNS]], [[r, *self.table("epdms", [r])[r].values()] for r in rows]
        )
        for conv in CONVENTIONS:
            lines += ["", f"Open loop ({conv} convention): L2 (m) and collision rate (%)", ""]
            cols = [c for c in OPEN_LOOP_COLUMNS if c.endswith(conv)]
            head = [f"{m} {h}" for m in ("L2", "Col.") for h in ("1s", "2s", "3s", "avg")]
            lines += _md_table(["Planner", *head], [[r, *[self.rows[r][c] for c in cols]] for r in rows], digits=2)
        if self.notes:
            lines += ["", *self.notes]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_markdown()


def _key(table: str, col: str) -> str:
    return f"{col}_filtered" if table == "epdms" else col


def _md_table(header: list[str], body: list[list[Any]], digits: int = 1) -> list[str]:
    def fmt(v: Any) -> str:
        if isinstance(v, str):
            return v
        return "n/a" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"

    out = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    out += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in body]
    return out


def epdms_subscores(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The EPDMS sub-scores of scorer output: NC, EP and TTC in their EPDMS variants (``nc_epdms``, ``ep_epdms``,
    ``ttc_epdms``)."""
    sub = {k: np.asarray(metrics[k], dtype=np.float64) for k in FILTERED_KEYS}
    sub["nc"] = np.asarray(metrics.get("nc_epdms", metrics["nc"]), dtype=np.float64)
    sub["ep"] = np.asarray(metrics.get("ep_epdms", metrics["ep"]), dtype=np.float64)
    sub["ttc"] = np.asarray(metrics.get("ttc_epdms", metrics["ttc"]), dtype=np.float64)
    return sub


def scorer_open_loop(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    """Per-scene open-loop values from the scorer's per-convention keys (NaN where a collision value is left
    out), or None if the scorer did not return them."""
    out = {}
    for conv in CONVENTIONS:
        for h in HORIZONS:
            l2, col, valid = f"l2_{h}s_{conv}", f"collision_{h}s_{conv}", f"collision_{h}s_valid_{conv}"
            if l2 not in metrics or col not in metrics:
                return None
            out[l2] = np.asarray(metrics[l2], dtype=np.float64)
            ok = np.asarray(metrics.get(valid, np.ones_like(metrics[col])), dtype=bool)
            out[col] = np.where(ok, np.asarray(metrics[col], dtype=np.float64), np.nan)
    return out


def _row(
    metrics: dict[str, np.ndarray], epdms_sub: dict[str, np.ndarray], open_loop: dict[str, np.ndarray]
) -> dict[str, float]:
    extra = ("ep_epdms", "ttc_epdms", "epdms_unfiltered", "endpoint_l1")
    row = {c: 100.0 * float(np.mean(metrics[c])) for c in PDMS_COLUMNS + EPDMS_COLUMNS + extra if c in metrics}
    if "endpoint_l1" in row:
        row["endpoint_l1"] /= 100.0  # a distance in metres, not a score
    row.update({f"{c}_filtered": 100.0 * float(np.mean(epdms_sub[c])) for c in EPDMS_COLUMNS})
    for conv in CONVENTIONS:
        for m, scale in (("l2", 1.0), ("collision", 100.0)):
            vals = []
            for h in HORIZONS:
                k = f"{m}_{h}s_{conv}"
                v = open_loop[k]
                value = scale * float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
                row[k] = value
                vals.append(value)
            row[f"{m}_avg_{conv}"] = float(np.mean(vals))
    return row


# ---------------------------------------------------------------------------------------- evaluate
def evaluate(
    planner: Planner | Any,
    suite: str = "navtest",
    n_scenes: int | None = None,
    scenes: Sequence[Scene] | None = None,
    batch_size: int = 256,
    name: str = "Planner",
    obs: str = "vector",
    on_invalid: str = "raise",
    baselines: bool = True,
    progress_bar: bool = False,
) -> EvalResult:
    """Evaluate a planner on the first ``n_scenes`` query seeds of ``suite`` (or on ``scenes``).

    :param planner: a callable from a batch of observations (``(N, OBS_DIM)`` vectors, or as ``obs`` says)
        to plans ``(N, 8, 3)``, or an SB3 model (``model.predict(obs, deterministic=True)``; its observation
        space decides the observation kind); None evaluates only the baseline rows
    :param suite: "train", "navtest" or "navhard"
    :param n_scenes: evaluate the first ``n_scenes`` scenes (all by default)
    :param scenes: a custom list of scenes instead of a suite
    :param batch_size: observations per planner call and plans per scorer call
    :param name: the planner's row name
    :param obs: observation kind for a callable planner ("vector", "bev" or "dict")
    :param on_invalid: "raise" or "zero" for NaN / inf plans of the planner
    :param baselines: add the "Human" and "Constant velocity" rows
    :param progress_bar: show a tqdm progress bar of the scenes (a scene counts once all its rows are scored)
    """
    if on_invalid not in ON_INVALID:
        raise ValueError(f"on_invalid must be one of {list(ON_INVALID)}, got {on_invalid!r}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if planner is None and not baselines:
        raise ValueError("nothing to evaluate: planner is None and baselines=False")
    if planner is not None and name in (HUMAN, CONSTANT_VELOCITY):
        raise ValueError(f"name must differ from the baseline rows {[HUMAN, CONSTANT_VELOCITY]}, got {name!r}")
    store = get_store(suite, scenes)
    seeds = store.seeds if n_scenes is None else store.seeds[: int(n_scenes)]
    if n_scenes is not None and (int(n_scenes) < 1 or int(n_scenes) > len(store.seeds)):
        raise ValueError(f"n_scenes must be in [1, {len(store.seeds)}], got {n_scenes}")
    from tqdm.auto import tqdm

    # the bar counts scenes: a scene is done once every row's plan of it is scored (planning is counted with its batch)
    bar = tqdm(total=len(seeds), desc=f"evaluate {name}", unit="scene", disable=not progress_bar)
    store.prefetch(seeds)
    scene_list = [store.scene(s) for s in seeds]
    kind = _obs_kind_of(planner, obs)

    plan_sets: dict[str, np.ndarray] = {}
    if planner is not None:
        chunks = []
        for b in range(0, len(seeds), batch_size):
            items = [store.observation(s, kind) for s in seeds[b : b + batch_size]]
            batch = {k: np.stack([it[k] for it in items]) for k in items[0]} if kind == "dict" else np.stack(items)
            chunks.append(run_planner(planner, batch))
        plan_sets[name] = np.concatenate(chunks)
    human = human_plans(scene_list)
    baseline_sets: dict[str, np.ndarray] = {}
    if baselines:
        baseline_sets[HUMAN] = human
        baseline_sets[CONSTANT_VELOCITY] = constant_velocity_plans(np.array([s.ego.speed for s in scene_list]))
    plan_sets = {**baseline_sets, **plan_sets}

    n = len(scene_list)
    checked = {
        row: check_plans(plans, n, on_invalid if row == name else "raise", name=f"plans of {row!r}")
        for row, plans in plan_sets.items()
    }
    parts: dict[str, list[dict[str, np.ndarray]]] = {row: [] for row in plan_sets}
    for b in range(0, n, batch_size):  # scene batch by scene batch, every row (a plan's scores do not depend on its batch)
        batch_scenes = scene_list[b : b + batch_size]
        idx = np.arange(len(batch_scenes))
        for row, (arr, bad) in checked.items():
            parts[row].append(score_plans(batch_scenes, arr[b : b + batch_size], idx, bad[b : b + batch_size]))
        bar.update(len(idx))
    metrics = {row: {k: np.concatenate([p[k] for p in ps]) for k in ps[0]} for row, ps in parts.items()}
    bar.close()

    # the human row: the human plan scored as any plan (tracked), with the open-loop values of the human plan
    from rtw_drive.scoring import human_filter_input, score_human

    human_direct = {k: np.asarray(v, dtype=np.float64) for k, v in score_human(scene_list).items()}
    if HUMAN in metrics:
        closed_loop = {k: v for k, v in human_direct.items() if not k.startswith(("l2_", "collision_"))}
        metrics[HUMAN] = {**metrics[HUMAN], **closed_loop}
    # the filter's input: the human plan tracked and scored alone (EP = HC = 1; EC is not filtered)
    human_sub = {**human_filter_input(scene_list), "ec": np.ones(n)}

    human_col = None
    rows, per_scene = {}, {}
    for row, plans in plan_sets.items():
        m = metrics[row]
        # every row, the human's own included, is filtered as the scorer filters it
        sub = human_filter(epdms_subscores(m), human_sub, m.get("ec_available", 1.0))
        ol = scorer_open_loop(m)
        if ol is None:  # a scorer without per-convention keys: compute them here
            if human_col is None:
                human_col = np.stack([waypoint_collisions(s, h[None])[0] for s, h in zip(scene_list, human, strict=True)])
            ol = open_loop_metrics(scene_list, np.nan_to_num(np.asarray(plans, dtype=np.float64)), human_col)
        rows[row] = _row(m, sub, ol)
        per_scene[row] = {**m, **{f"{k}_filtered": v for k, v in sub.items()}, **ol}
    left_out = int(sum((1.0 - human_direct.get(f"collision_{h}s_valid", np.ones(n))).sum() for h in HORIZONS))
    notes = [
        "EPDMS with the human filter on (NAVSIM v2): a sub-score the human gets 0 on counts as 1 (not for the Human row).",
        "Human: the human plan (8 poses) tracked and scored as any plan, as NAVSIM scores its human agent.",
        "Open-loop collisions leave out scene waypoints where the human itself collides"
        + (f" ({left_out} of {3 * n} scene-horizons at the 1/2/3 s marks)." if left_out else "."),
    ]
    return EvalResult(rows, per_scene, [s.scene_id for s in scene_list], np.asarray(seeds), store.suite, notes)
