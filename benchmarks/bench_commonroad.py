"""CommonRoad validation: human rows before and after an importer change, the failures that remain, map seams, and
scoring throughput on real scenes beside generated ones, and how far each file's recorded headings are off its
vehicles' direction of travel.

Prints, per file of ../shared/data/commonroad (markdown tables):

0. recorded headings against the direction of travel over moving vehicles (> 2 m/s): the absolute difference to
   the direction of the raw displacement (central differences of the recorded positions), median and 95th
   percentile, and the importer's own measure (rtw_drive.scenes.commonroad.headings.heading_stats: smoothed
   positions, nearly straight paths; signed median = the bias) with what ``heading="auto"`` makes of it;
1. queries (NAVSIM-style: 1.5 s of past and 4 s of future; and with ``min_past=0``) and the human's scores (NC DAC
   EP TTC C PDMS EPDMS, x 100: the logged future scored as a plan, i.e. tracked, as NAVSIM scores its human
   agent), from the strict queries where a file has any, else from ``min_past=0``: for the importer at git
   revision ``--before`` (default HEAD, loaded in a subprocess from ``git archive``) and for the imported one (the
   working tree's) with each ``heading`` mode of ``--headings``, all scored by the imported scorer; plus DAC by
   this script's own per-polygon corner check (each drivable polygon alone, a corner on a boundary is outside:
   docs/scoring.md section 3) on the same tracked states, and how far the tracked human plan strays from the log;
2. every query whose human fails NC, DAC or TTC, with its class: ``tracking`` (the logged trajectory scored
   without tracking passes: the LQR-tracked plan leaves the recorded path), ``dimensions`` (the logged trajectory
   fails with the Pacifica's box but the recorded vehicle's own box does not), ``data`` (the recorded vehicle's
   own box is off the mapped road, or overlaps another recorded box), ``rule`` (TTC's constant-velocity
   projection flags the logged trajectory itself);
3. what the map building changed on each whole map (seams closed, area added, widest piece added or removed);
4. scoring throughput (plans/s, warm caches) on all these real queries and as many generated navtest scenes.

Failures, throughput and renders use the last mode of ``--headings``.

With ``--figures`` it writes BEV renders (rtw_drive.render_bev) to docs/figures/: one query per file
(``commonroad_<file>.png``), the first query of each failure class per file and metric
(``commonroad_fail_<file>_<metric>_<class>.png``), with the tracked Pacifica (red), the Pacifica on the logged
pose (dashed), the recorded vehicle's own box (green) and the offending corners or agent at the failing step, and,
per file whose headings the last mode derives from the motion, the first query that fails before and passes after,
tracked both ways (``commonroad_heading_<file>.png``).

Run (one core, one BLAS thread)::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c 0 \\
        .venv/bin/python benchmarks/bench_commonroad.py --before HEAD --scorer HEAD --figures

``--before`` names the commit whose importer is the "before" row (HEAD while a change is uncommitted; the commit
before the change once it is committed). ``--scorer REV`` scores with ``envs/rtw_drive`` as committed at REV and
the working tree's importer (``envs/rtw_drive/scenes/commonroad``) on top of it (the script re-runs itself on such
a copy), so that uncommitted work elsewhere in the package does not enter the figures; without it, everything is
the working tree's.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import rtw_drive
import shapely
from rtw_drive.scenes.commonroad import CommonRoadImportError, load_commonroad
from rtw_drive.scenes.commonroad.drivable import MAP_TOLERANCE, closing_stats, lanelet_polygon
from rtw_drive.scenes.commonroad.headings import HEADING_MODES, heading_stats, use_motion
from rtw_drive.scenes.commonroad.map import _Map
from rtw_drive.scenes.commonroad.queries import _VEHICLE_TYPES
from rtw_drive.scenes.commonroad.reader import _read, _track, _xml_states
from rtw_drive.scenes.scene import Scene
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "commonroad"
COLUMNS = ("nc", "dac", "ep", "ttc", "comfort", "pdms", "epdms")
EGO_LENGTH = EGO_FRONT + EGO_REAR
CENTER_OFFSET = (EGO_FRONT - EGO_REAR) / 2.0
#: set in the re-run of ``--scorer``: the revision whose envs/rtw_drive it runs on
_OVERLAY = "RTW_BENCH_SCORER_REV"

#: loads every file with the importer found first on sys.path (the ``--before`` revision) and dumps the scenes
_DUMP = """
import json, sys, warnings
import rtw_drive
files, out = json.loads(sys.argv[1]), {}
for f in files:
    out[f] = {}
    for label, kwargs in (("strict", {}), ("relaxed", {"min_past": 0.0})):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out[f][label] = [s.to_dict() for s in rtw_drive.load_commonroad(f, **kwargs)]
        except ValueError as exc:  # CommonRoadImportError
            out[f][label] = str(exc).split(": ", 1)[-1]
json.dump(out, open(sys.argv[2], "w"))
"""


# ---------------------------------------------------------------------------------------------------- loading
def _load_after(files: list[Path], heading: str) -> dict[str, dict[str, list[Scene] | str]]:
    out: dict[str, dict[str, list[Scene] | str]] = {}
    for f in files:
        out[str(f)] = {}
        for label, kwargs in (("strict", {}), ("relaxed", {"min_past": 0.0})):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    out[str(f)][label] = load_commonroad(f, heading=heading, **kwargs)
            except CommonRoadImportError as exc:
                out[str(f)][label] = str(exc).split(": ", 1)[-1]
    return out


def _load_before(files: list[Path], rev: str) -> dict[str, dict[str, list[Scene] | str]]:
    """The queries of the importer at git revision ``rev`` (its rtw_drive package, in a subprocess), as scenes."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "envs/rtw_drive"], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        dump = Path(tmp) / "scenes.json"
        env = dict(os.environ, PYTHONPATH=str(Path(tmp) / "envs"))
        subprocess.run([sys.executable, "-c", _DUMP, json.dumps([str(f) for f in files]), str(dump)], env=env, check=True)
        raw = json.loads(dump.read_text())
    return {
        f: {k: [Scene.from_dict(d) for d in v] if isinstance(v, list) else v for k, v in by.items()} for f, by in raw.items()
    }


def _scored(by: dict[str, list[Scene] | str]) -> list[Scene]:
    strict, relaxed = by["strict"], by["relaxed"]
    return strict if isinstance(strict, list) and strict else relaxed if isinstance(relaxed, list) else []


def _reason(by: dict[str, list[Scene] | str]) -> str:
    return next((v for v in by.values() if isinstance(v, str)), "")


def _count(v: list[Scene] | str) -> int:
    return len(v) if isinstance(v, list) else 0


# ---------------------------------------------------------------------------------------------------- geometry
def _box(poses: np.ndarray, length: float, width: float, offset: float) -> np.ndarray:
    """(T, 4, 2) corners of boxes whose centre is ``offset`` ahead of the rear-axle poses (T, 3)."""
    x, y, h = (poses[:, k : k + 1] for k in range(3))
    lon = np.array([1.0, 1.0, -1.0, -1.0]) * length / 2.0 + offset
    lat = np.array([1.0, -1.0, -1.0, 1.0]) * width / 2.0
    return np.stack([x + np.cos(h) * lon - np.sin(h) * lat, y + np.sin(h) * lon + np.cos(h) * lat], axis=-1)


def _pacifica(poses: np.ndarray) -> np.ndarray:
    return _box(poses, EGO_LENGTH, EGO_WIDTH, CENTER_OFFSET)


def _own_box(scene: Scene) -> np.ndarray:
    """The recorded vehicle's own box on its logged poses (same box centre as the Pacifica's)."""
    return _box(scene.human_states[:, :3], scene.metadata["ego_length"], scene.metadata["ego_width"], CENTER_OFFSET)


def _polygons(scene: Scene) -> list[shapely.Polygon]:
    return [shapely.Polygon(a.exterior, a.holes) for a in scene.drivable_areas]


def _corners_off(scene: Scene, corners: np.ndarray) -> np.ndarray:
    """(T, 4): corner strictly inside no drivable polygon, each polygon tested on its own."""
    inside = np.zeros(corners.shape[:2], dtype=bool)
    for p in _polygons(scene):
        inside |= shapely.contains_xy(p, corners[..., 0], corners[..., 1])
    return ~inside


def _max_out(scene: Scene, corners: np.ndarray) -> float:
    """How far (m) the corners that are off the drivable area lie from it, at most."""
    off = _corners_off(scene, corners)
    if not off.any():
        return 0.0
    return float(shapely.distance(shapely.union_all(_polygons(scene)), shapely.points(corners[off])).max())


def _hits(scene: Scene, corners: np.ndarray) -> list[tuple[int, int]]:
    """(step, agent index) where the box ``corners[t]`` intersects an agent's recorded box."""
    out = []
    for i, a in enumerate(scene.agents):
        boxes = _box(np.asarray(a.states)[:, :3], a.length, a.width, 0.0)
        for t in np.flatnonzero(a.valid):
            if shapely.Polygon(corners[t]).intersects(shapely.Polygon(boxes[t])):
                out.append((int(t), i))
                break
    return sorted(out)


def _tracked(scene: Scene) -> np.ndarray:
    """(41, >= 3) tracked states of the human plan, world frame, as the scorer tracks it."""
    track_plans = getattr(rtw_drive.scoring, "track_plans", None)
    if track_plans is not None:
        return np.asarray(track_plans(scene, scene.human_plan[None]))[0]
    from rtw_drive.scoring.reference import track_plan  # scorers without track_plans

    return np.asarray(track_plan(scene, scene.human_plan))


# ---------------------------------------------------------------------------------------------------- failures
def _ttc_hit(scene: Scene, states: np.ndarray) -> tuple[int, int, float] | None:
    """(step, agent index, dt) of the first TTC projection of the Pacifica on ``states`` (41, >= 4: x, y, heading,
    speed) that meets an agent box: docs/scoring.md's projection without its at-fault filters, to pick what to draw."""
    boxes = [(a, _box(np.asarray(a.states)[:, :3], a.length, a.width, 0.0)) for a in scene.agents]
    for t in range(len(states)):
        for dt in (0.3, 0.6, 0.9):
            k = t + round(dt * 10)
            if k >= len(states):
                continue
            x, y, h, v = states[t, :4]
            ego = shapely.Polygon(_pacifica(np.array([[x + np.cos(h) * abs(v) * dt, y + np.sin(h) * abs(v) * dt, h]]))[0])
            for i, (a, box) in enumerate(boxes):
                if a.valid[k] and ego.intersects(shapely.Polygon(box[k])):
                    return t, i, dt
    return None


def _drift(scene: Scene, tracked: np.ndarray) -> str:
    """How far the tracked human plan leaves the log, and the two inputs that drive it most."""
    d = tracked[:, :2] - scene.human_states[:, :2]
    h = scene.human_states[:, 2]
    lateral = np.abs(-d[:, 0] * np.sin(h) + d[:, 1] * np.cos(h)).max()
    move = np.diff(scene.human_states[:, :2], axis=0)
    slip = np.degrees(np.angle(np.exp(1j * (np.arctan2(move[:, 1], move[:, 0]) - 0.5 * (h[1:] + h[:-1])))))
    slip = slip[np.linalg.norm(move, axis=1) > 0.05]
    return (
        f"tracked path up to {np.linalg.norm(d, axis=1).max():.2f} m from the log ({lateral:.2f} m sideways); "
        f"a0 {scene.ego.acceleration:+.1f} m/s^2, heading minus travel direction "
        f"{slip.mean() if len(slip) else 0.0:+.1f} deg on average"
    )


def _classify(scene: Scene, metric: str, logged: dict[str, float], tracked: np.ndarray) -> tuple[str, str, int, tuple]:
    """(class, evidence, step, (agent index, TTC dt) to draw) of a human failure of ``metric`` ("nc", "dac", "ttc")."""
    size = f"{scene.metadata['ego_length']:.1f} x {scene.metadata['ego_width']:.2f} m"
    if metric == "dac":
        off_tracked = _corners_off(scene, _pacifica(tracked[:, :3])).any(axis=1)
        off_logged = _corners_off(scene, _pacifica(scene.human_states[:, :3])).any(axis=1)
        off_own = _corners_off(scene, _own_box(scene)).any(axis=1)
        if logged["dac"] >= 1.0 and not off_logged.any():
            return "tracking", f"logged Pacifica on the road; {_drift(scene, tracked)}", int(np.argmax(off_tracked)), ()
        if off_own.any():
            out = _max_out(scene, _own_box(scene))
            text = f"the recorded vehicle's own box ({size}) leaves the mapped road by up to {out:.2f} m"
            return "data", text, int(np.argmax(off_own)), ()
        out = _max_out(scene, _pacifica(scene.human_states[:, :3]))
        text = f"the recorded vehicle ({size}) stays on the road, the Pacifica (5.2 x 2.30 m) leaves it by {out:.2f} m"
        return "dimensions", text, int(np.argmax(off_logged)), ()
    if metric == "nc":
        if logged["nc"] >= 1.0:
            hits = _hits(scene, _pacifica(tracked[:, :3]))
            step, agent = hits[0] if hits else (0, None)
            return "tracking", f"logged trajectory without contact; {_drift(scene, tracked)}", step, (agent, None)
        own = _hits(scene, _own_box(scene))
        if own:
            text = (
                f"recorded boxes of the ego ({size}) and agent {scene.agents[own[0][1]].id} overlap at {own[0][0] / 10:.1f} s"
            )
            return "data", text, own[0][0], (own[0][1], None)
        hits = _hits(scene, _pacifica(scene.human_states[:, :3]))
        step, agent = hits[0] if hits else (0, None)
        return "dimensions", f"the recorded vehicle ({size}) clears the agent, the Pacifica does not", step, (agent, None)
    if logged["ttc"] >= 1.0:
        hit = _ttc_hit(scene, tracked)
        text = f"logged trajectory passes TTC; {_drift(scene, tracked)}"
        return "tracking", text, hit[0] if hit else 0, hit[1:] if hit else ()
    hit = _ttc_hit(scene, scene.human_states)
    where = f" (agent {scene.agents[hit[1]].id}, from {hit[0] / 10:.1f} s, {hit[2]:g} s ahead)" if hit else ""
    text = f"TTC's constant-velocity projection meets an agent on the logged trajectory itself{where}"
    return "rule", text, hit[0] if hit else 0, hit[1:] if hit else ()


def _render_failure(scene: Scene, metric: str, cls: str, step: int, draw: tuple, tracked: np.ndarray, m: dict,
                    out: Path) -> None:  # fmt: skip
    """A close-up render at the failing step: tracked Pacifica (red), Pacifica on the logged pose (dashed), the
    recorded vehicle's own box (green), offending corners (x), the agent involved and TTC's projection (orange)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon as Patch

    def uv(xy: np.ndarray) -> np.ndarray:
        e = scene.world_to_ego(np.asarray(xy, dtype=np.float64))
        return np.stack([-e[..., 1], e[..., 0]], axis=-1)

    def outline(box: np.ndarray, **kw: object) -> None:
        ax.add_patch(Patch(uv(box), closed=True, fill=False, **kw))

    states = scene.human_states if cls in ("rule", "data", "dimensions") else tracked
    tb, lb, ob = _pacifica(tracked[:, :3])[step], _pacifica(scene.human_states[:, :3])[step], _own_box(scene)[step]
    cx, cy = scene.world_to_ego(tb.mean(axis=0)[None])[0]
    fig = Figure(figsize=(5.0, 5.4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 0.92))
    title = f"{scene.scene_id}\n{metric.upper()} = {m[metric]:g} ({cls}), t = {step / 10:.1f} s"
    rtw_drive.render_bev(scene, ax=ax, extent=(cx - 14.0, cx + 14.0, cy - 14.0, cy + 14.0), human_score=m, title=title)
    ax.title.set_fontsize(8)
    outline(ob, ec="#1a9641", lw=1.6, zorder=20, label="recorded vehicle")
    outline(lb, ec="black", ls="--", lw=1.2, zorder=20, label="Pacifica, logged pose")
    outline(tb, ec="#d7191c", lw=1.6, zorder=21, label="Pacifica, tracked")
    if metric == "dac":
        for box in (tb, lb, ob):
            bad = _corners_off(scene, box[None])[0]
            if bad.any():
                p = uv(box[bad])
                ax.plot(p[:, 0], p[:, 1], "x", color="#d7191c", ms=10, mew=2, zorder=22)
    elif draw and draw[0] is not None:
        agent, dt = draw
        a = scene.agents[agent]
        k = step + (round(dt * 10) if dt else 0)
        outline(_box(np.asarray(a.states)[k : k + 1, :3], a.length, a.width, 0.0)[0], ec="#ff7f00", lw=2.0, zorder=22,
                label=f"agent {a.id}" + (f" at t + {dt:g} s" if dt else ""))  # fmt: skip
        if dt:
            x, y, h, v = states[step, :4]
            moved = np.array([[x + np.cos(h) * abs(v) * dt, y + np.sin(h) * abs(v) * dt, h]])
            outline(_pacifica(moved)[0], ec="#ff7f00", ls=":", lw=1.6, zorder=22, label=f"TTC projection, {dt:g} s")
    ax.legend(loc="lower right", fontsize=6, framealpha=0.85)
    fig.savefig(out)


# ---------------------------------------------------------------------------------------------------- headings
def _vehicle_tracks(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """(times, states) at the file's own time step of every vehicle of ``path``, as the importer reads them."""
    scenario = _read(path)
    cache: dict[str, object] = {}

    def xml_states() -> object:
        if "states" not in cache:
            cache["states"] = _xml_states(path)
        return cache["states"]

    tracks = []
    for ob in scenario.dynamic_obstacles:
        if ob.obstacle_type.name in _VEHICLE_TYPES:
            try:
                tracks.append(_track(ob, float(scenario.dt), xml_states))
            except CommonRoadImportError:
                continue
    return tracks


def _raw_heading_error(tracks: list[tuple[np.ndarray, np.ndarray]], speed: float = 2.0) -> np.ndarray:
    """Degrees: |recorded heading - direction of the displacement| (central differences of the recorded positions)
    over the states of vehicles moving faster than ``speed``."""
    out = []
    for times, states in tracks:
        if len(times) < 3:
            continue
        d = states[2:, :2] - states[:-2, :2]
        moving = np.linalg.norm(d, axis=1) / (times[2:] - times[:-2]) > speed
        error = np.angle(np.exp(1j * (states[1:-1, 2] - np.arctan2(d[:, 1], d[:, 0]))))
        out.append(np.abs(error[moving]))
    return np.degrees(np.concatenate(out)) if out else np.zeros(0)


def _heading_table(files: list[Path]) -> None:
    print("| file | moving states | \\|heading - displacement\\| median | p95 | importer: bias (signed median) | median | p95 "
          "| states | vehicles | heading=\"auto\" |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for f in files:
        tracks = _vehicle_tracks(f)
        raw = _raw_heading_error(tracks)
        st = heading_stats(tracks)
        cells = [f"{len(raw)}", *(f"{np.percentile(raw, q):.3f}" if len(raw) else "-" for q in (50, 95))]
        cells += [f"{st[k]:+.3f}" if k == "heading_bias_deg" else f"{st[k]:.3f}" if st[k] is not None else "-"
                  for k in ("heading_bias_deg", "heading_error_deg", "heading_error_p95_deg")]  # fmt: skip
        cells += [f"{st['heading_samples']}", f"{st['heading_vehicles']}", "motion" if use_motion("auto", st) else "recorded"]
        print(f"| {f.stem} | " + " | ".join(cells) + " |")
    print("\nDegrees. Raw: the recorded heading against the direction of the displacement between the neighbouring")
    print("recorded positions, states faster than 2 m/s. Importer: against the direction of travel of the smoothed")
    print('positions, states faster than 2 m/s on paths of curvature <= 0.002 1/m; heading="auto" takes the motion')
    print("where |bias| > 0.25 deg on >= 50 states.")


def _render_heading(before: Scene, after: Scene, step: int, m_before: dict, m_after: dict, out: Path) -> None:
    """A close-up at ``step``: the Pacifica tracked on the plan with the recorded headings (red) and with the headings
    the importer derived (blue), the Pacifica on the logged pose (dashed), each tracked path's rear axle."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon as Patch

    def uv(xy: np.ndarray) -> np.ndarray:
        e = after.world_to_ego(np.asarray(xy, dtype=np.float64))
        return np.stack([-e[..., 1], e[..., 0]], axis=-1)

    tracked = {"recorded": _tracked(before), after.metadata["heading_source"]: _tracked(after)}
    box = _pacifica(tracked["recorded"][:, :3])[step]
    cx, cy = after.world_to_ego(box.mean(axis=0)[None])[0]
    fig = Figure(figsize=(5.0, 5.4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 0.92))
    title = (f"{after.scene_id}, t = {step / 10:.1f} s: DAC {m_before['dac']:g} -> {m_after['dac']:g}, "
             f"PDMS {m_before['pdms']:.2f} -> {m_after['pdms']:.2f}")  # fmt: skip
    rtw_drive.render_bev(after, ax=ax, extent=(cx - 14.0, cx + 14.0, cy - 14.0, cy + 14.0), show_human=False, title=title)
    ax.title.set_fontsize(8)
    logged = _pacifica(after.human_states[:, :3])[step]
    ax.add_patch(Patch(uv(logged), closed=True, fill=False, ec="black", ls="--", lw=1.2, zorder=20, label="Pacifica, logged"))
    for (name, states), color in zip(tracked.items(), ("#d7191c", "#2b83ba"), strict=True):
        label = f"tracked, {name} headings"
        ax.add_patch(
            Patch(uv(_pacifica(states[:, :3])[step]), closed=True, fill=False, ec=color, lw=1.6, zorder=21, label=label)
        )
        path = uv(states[: step + 1, :2])
        ax.plot(path[:, 0], path[:, 1], color=color, lw=1.0, zorder=21)
        bad = _corners_off(after, _pacifica(states[step : step + 1, :3]))[0]
        if bad.any():
            p = uv(_pacifica(states[step : step + 1, :3])[0][bad])
            ax.plot(p[:, 0], p[:, 1], "x", color=color, ms=10, mew=2, zorder=22)
    ax.legend(loc="lower right", fontsize=6, framealpha=0.85)
    fig.savefig(out)


# ---------------------------------------------------------------------------------------------------- throughput
def _noisy_plans(scenes: list, g: int, rng: np.random.Generator) -> np.ndarray:
    """G plans per scene: the human plan plus lateral / longitudinal perturbations (a GRPO group's spread)."""
    human = np.stack([s.human_plan for s in scenes])[:, None]
    t = np.linspace(0.125, 1.0, 8)[None, None, :]
    plans = np.repeat(human, g, axis=1).copy()
    plans[..., 0] *= rng.uniform(0.7, 1.3, size=(len(scenes), g, 1))
    plans[..., 1] += rng.normal(0.0, 1.0, size=(len(scenes), g, 1)) * t
    return plans


def _throughput(real: list, generated: list, g: int, repeats: int, seed: int) -> dict[str, float]:
    """Plans/s on the real and the generated scenes, alternating one scoring call of each per repeat (warm caches), so
    that load from other processes falls on both alike; medians over the repeats, and the median per-repeat ratio."""
    rng = np.random.default_rng(seed)
    out: dict[str, float] = {}
    for name, scenes in (("real", real), ("generated", generated)):
        t0 = time.perf_counter()
        rtw_drive.score(scenes, _noisy_plans(scenes, g, rng))  # builds whatever per-scene caches are not built yet
        out[f"{name}_first"] = time.perf_counter() - t0
    rates: dict[str, list[float]] = {"real": [], "generated": []}
    for _ in range(repeats):
        for name, scenes in (("real", real), ("generated", generated)):
            plans = _noisy_plans(scenes, g, rng)
            t0 = time.perf_counter()
            rtw_drive.score(scenes, plans)
            rates[name].append(len(scenes) * g / (time.perf_counter() - t0))
    out["real"], out["generated"] = float(np.median(rates["real"])), float(np.median(rates["generated"]))
    out["ratio"] = float(np.median(np.array(rates["real"]) / np.array(rates["generated"])))
    return out


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


# ---------------------------------------------------------------------------------------------------- main
Rows = dict[str, tuple[list[Scene], dict[str, np.ndarray]]]


def _passes(m: dict[str, np.ndarray], i: int) -> bool:
    return min(m["nc"][i], m["dac"][i], m["ttc"][i]) >= 1.0


def _rerun_on_committed_scorer(rev: str, argv: list[str]) -> int:
    """Re-run this script on ``envs/rtw_drive`` as committed at ``rev`` with the working tree's importer on top."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "envs/rtw_drive"], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        importer = Path(tmp) / "envs" / "rtw_drive" / "scenes" / "commonroad"
        shutil.rmtree(importer)
        shutil.copytree(ROOT / "envs" / "rtw_drive" / "scenes" / "commonroad", importer,
                        ignore=shutil.ignore_patterns("__pycache__"))  # fmt: skip
        env = dict(os.environ, PYTHONPATH=str(Path(tmp) / "envs"), **{_OVERLAY: rev})
        return subprocess.run([sys.executable, __file__, *argv], env=env, check=False).returncode


def _print_header(argv: list[str], before: str, modes: list[str]) -> None:
    print("# command: OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python " + " ".join(["benchmarks/bench_commonroad.py", *argv]))
    here = Path(rtw_drive.__file__).parent
    scoring, importer = "envs/rtw_drive/scoring", "envs/rtw_drive/scenes/commonroad"
    if os.environ.get(_OVERLAY) is not None:
        rev = os.environ[_OVERLAY]
        changed = _git("log", "-1", "--format=%h", rev, "--", scoring)
        print(f"# scorer: envs/rtw_drive as committed at {rev} ({_git('rev-parse', '--short', rev)}; {scoring} last "
              f"changed in {changed}), copied to {here}")  # fmt: skip
    elif here.resolve().is_relative_to(ROOT):
        dirty = " plus uncommitted changes" if _git("status", "--porcelain", "--", scoring) else ""
        print(f"# scorer: {scoring} at commit {_git('log', '-1', '--format=%h', '--', scoring)}{dirty}")
    else:
        print(f"# scorer and importer: rtw_drive imported from {here}, not from this checkout")
    dirty = " plus uncommitted changes" if _git("status", "--porcelain", "--", importer) else ""
    print(f"# importer: before = {before or '-'} ({_git('rev-parse', '--short', before) if before else '-'}), after = "
          f"the working tree's {importer} (commit {_git('log', '-1', '--format=%h', '--', importer)}{dirty}), "
          f"heading = {', '.join(modes)}\n")  # fmt: skip


def _human_rows(files: list[Path], before: dict, after: dict, modes: list[str]) -> tuple[Rows, Rows]:
    """Print the human rows; return those of the before importer and of the last heading mode."""
    header = "| file | importer | queries (1.5 s past) | queries (min_past=0) | " + " | ".join(c.upper() for c in COLUMNS)
    header += " | DAC own check | tracking dev. m |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    rows: Rows = {}
    before_rows: Rows = {}
    for f in files:
        variants = [("before", before.get(str(f)))] + [(f"after, heading={mode}", after[mode][str(f)]) for mode in modes]
        for label, loaded in variants:
            if loaded is None:
                continue
            scored = _scored(loaded)
            n = f"{_count(loaded['strict'])} | {_count(loaded['relaxed'])}"
            if not scored:
                print(f"| {f.stem} | {label} | {n} | " + " | ".join("-" for _ in COLUMNS) + f" | - | - ({_reason(loaded)}) |")
                continue
            m = rtw_drive.score(scored, np.stack([s.human_plan for s in scored])[:, None])
            m = {k: v[:, 0] for k, v in m.items()}
            tracked = [_tracked(s) for s in scored]
            dev = [
                np.linalg.norm(t[:, :2] - s.human_states[:, :2], axis=1).max() for t, s in zip(tracked, scored, strict=True)
            ]
            off = [_corners_off(s, _pacifica(t[:, :3])).any() for t, s in zip(tracked, scored, strict=True)]
            own = f"{100 * (1.0 - np.mean(off)):.1f}"
            if label == "before":
                before_rows[f.stem] = (scored, m)
            elif label == f"after, heading={modes[-1]}":
                rows[f.stem] = (scored, m)
            cells = " | ".join(f"{100 * m[c].mean():.1f}" for c in COLUMNS)
            print(f"| {f.stem} | {label} | {n} | {cells} | {own} | {np.mean(dev):.2f} (p90 {np.percentile(dev, 90):.2f}) |")
    print("\nHuman rows: strict queries (1.5 s of past) where a file has any, else min_past=0; all importers scored by")
    print("the scorer named above. DAC own check: the per-polygon corner rule applied here to the same tracked states.")
    print("Tracking dev.: mean (and 90th percentile) over the queries of the largest distance between the tracked human")
    print("plan and the logged trajectory (rear axle), m.")
    return before_rows, rows


def _failures(rows: Rows) -> dict[tuple[str, str, str], tuple]:
    """Print every human failure of NC, DAC or TTC with its class; return the first of each (file, metric, class)."""
    from rtw_drive.scoring import score_states

    print("\n| file | query | metric | class | evidence |\n|---|---|---|---|---|")
    examples: dict[tuple[str, str, str], tuple] = {}
    for stem, (scored, m) in rows.items():
        fails = [i for i in range(len(scored)) if not _passes(m, i)]
        if not fails:
            continue
        logged = score_states([scored[i] for i in fails], np.stack([scored[i].human_states for i in fails]),
                              np.arange(len(fails)))  # fmt: skip
        for j, i in enumerate(fails):
            scene, tracked = scored[i], _tracked(scored[i])
            for metric in ("nc", "dac", "ttc"):
                if m[metric][i] >= 1.0:
                    continue
                cls, evidence, step, draw = _classify(scene, metric, {k: float(v[j]) for k, v in logged.items()}, tracked)
                print(
                    f"| {stem} | {scene.scene_id.split('/', 1)[1]} | {metric.upper()} {m[metric][i]:g} | {cls} | {evidence} |"
                )
                examples.setdefault((stem, metric, cls), (scene, step, draw, tracked, {k: float(v[i]) for k, v in m.items()}))
    return examples


def _fixed_by_headings(before_rows: Rows, rows: Rows) -> dict[str, tuple]:
    """Per file whose headings come from the motion: the first query that fails before and passes after."""
    fixed: dict[str, tuple] = {}
    for stem, (scored, m) in rows.items():
        if stem not in before_rows or scored[0].metadata.get("heading_source") != "motion":
            continue
        old, mb = before_rows[stem]
        by_id = {s.scene_id: i for i, s in enumerate(old)}
        for i, scene in enumerate(scored):
            b = by_id.get(scene.scene_id)
            if b is None or _passes(mb, b) or not _passes(m, i):
                continue
            off = _corners_off(old[b], _pacifica(_tracked(old[b])[:, :3])).any(axis=1)
            step = int(np.argmax(off)) if off.any() else len(off) - 1
            print(f"\n{stem} {scene.scene_id.split('/', 1)[1]}: fails before (NC {mb['nc'][b]:g} DAC {mb['dac'][b]:g} "
                  f"TTC {mb['ttc'][b]:g}), passes after with headings from the motion")  # fmt: skip
            scores = ({k: float(v[b]) for k, v in mb.items()}, {k: float(v[i]) for k, v in m.items()})
            fixed[stem] = (old[b], scene, step, *scores)
            break
    return fixed


def _map_table(files: list[Path]) -> None:
    print(f"\nMap building at map_tolerance = {MAP_TOLERANCE} m, whole maps (lanelets as given -> drivable pieces):\n")
    print("| file | lanelets | pieces | holes | area m^2 | added m^2 | widest added | widest removed |")
    print("|---|---:|---|---|---:|---:|---:|---:|")
    for f in files:
        scenario = _read(f)
        raw = [lanelet_polygon(ll.left_vertices, ll.right_vertices) for ll in scenario.lanelet_network.lanelets]
        cmap = _Map(scenario, f)
        areas = cmap.drivable_areas(cmap.lanes)
        st = closing_stats(raw, [shapely.Polygon(a.exterior, a.holes) for a in areas if a.kind == "road"])
        print(f"| {f.stem} | {len(raw)} | {st['raw_parts']:.0f} -> {st['parts']:.0f} | {st['raw_holes']:.0f} -> "
              f"{st['holes']:.0f} | {st['raw_area']:,.0f} | {st['added_area']:.3f} | {100 * st['max_added_width']:.1f} cm | "
              f"{100 * st['max_removed_width']:.1f} cm |")  # fmt: skip


def _throughput_report(real: list[Scene], group: int, repeats: int, load_after: float) -> None:
    generated = rtw_drive.make_scenes("navtest", rtw_drive.suite_seeds("navtest")[: len(real)])
    tp = _throughput(real, generated, group, repeats, 0)
    print(f"\nLoading (all files, both min_past settings, one heading mode): {load_after:.1f} s")
    print(f"Scoring throughput, {len(real)} scenes x {group} plans, median of {repeats} alternating repeats (warm):")
    real_first, gen_first = tp["real_first"], tp["generated_first"]
    print(f"  CommonRoad scenes: {tp['real']:,.0f} plans/s (first call: {real_first:.2f} s, caches built by the human rows)")
    print(f"  generated navtest: {tp['generated']:,.0f} plans/s (first call incl. per-scene caches: {gen_first:.2f} s)")
    print(f"  ratio real / generated: {tp['ratio']:.2f}")


def _figures(rows: Rows, examples: dict, fixed: dict) -> None:
    from PIL import Image

    figs = ROOT / "docs" / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    for stem, (scored, m) in rows.items():
        k = len(scored) // 2
        scene = scored[k]
        img = rtw_drive.render_bev(scene, human_score={c: float(v[k]) for c, v in m.items()},
                                   extent=(-40.0, 80.0, -60.0, 60.0), title=scene.scene_id)  # fmt: skip
        Image.fromarray(img).save(figs / f"commonroad_{stem}.png")
    for (stem, metric, cls), (scene, step, draw, tracked, mm) in examples.items():
        _render_failure(scene, metric, cls, step, draw, tracked, mm, figs / f"commonroad_fail_{stem}_{metric}_{cls}.png")
    for stem, (old, new, step, mb, ma) in fixed.items():
        _render_heading(old, new, step, mb, ma, figs / f"commonroad_heading_{stem}.png")
    print(f"\nwrote {len(rows) + len(examples) + len(fixed)} figures to {figs}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=os.environ.get("RTW_COMMONROAD", str(DEFAULT_DATA)))
    parser.add_argument("--before", default="HEAD", help="git revision of the importer to compare with ('' for none)")
    parser.add_argument("--scorer", default="", help="git revision whose envs/rtw_drive scores (working tree importer on top)")
    parser.add_argument("--headings", default="auto", help="comma-separated heading= modes of the 'after' rows (last: main)")
    parser.add_argument("--group", type=int, default=8, help="plans per scene for the throughput figure")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--figures", action="store_true", help="write the renders to docs/figures/")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.headings.split(",") if m.strip()]
    if not modes or any(m not in HEADING_MODES for m in modes):
        parser.error(f"--headings: comma-separated values among {list(HEADING_MODES)}, got {args.headings!r}")
    if args.scorer and os.environ.get(_OVERLAY) is None:
        return _rerun_on_committed_scorer(args.scorer, argv)
    files = sorted(Path(args.data).glob("*.xml"))
    if not files:
        print(f"no CommonRoad files in {args.data}", file=sys.stderr)
        return 1
    _print_header(argv, args.before, modes)
    _heading_table(files)  # 0. recorded headings against the direction of travel
    print()
    t0 = time.perf_counter()
    after = {mode: _load_after(files, mode) for mode in modes}
    load_after = (time.perf_counter() - t0) / len(modes)
    before = _load_before(files, args.before) if args.before else {}
    before_rows, rows = _human_rows(files, before, after, modes)  # 1. human rows
    print(f"\nHuman failures (after, heading={modes[-1]}):")
    examples = _failures(rows)  # 2. failures
    fixed = _fixed_by_headings(before_rows, rows)
    _map_table(files)  # 3. map seams
    _throughput_report([s for scored, _ in rows.values() for s in scored], args.group, args.repeats, load_after)  # 4.
    if args.figures:
        _figures(rows, examples, fixed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
