"""The sub-scores of 41 states (section 3: NC, DAC, DDC, TLC, TTC, LK, progress and EP) and the open-loop
scores of the raw plan (sections 6 and 7: L2, collision, endpoint distance).
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import LineString, Point, Polygon

from rtw_drive.scenes.scene import DT, LIGHT_RED, N_PLAN, N_STATES, PLAN_STEP, Agent, Scene
from rtw_drive.scoring.reference.comfort import is_comfortable, state_comfort_signals
from rtw_drive.scoring.reference.constants import (
    AHEAD_DEG,
    BEHIND_DEG,
    DDC_BAD,
    DDC_OK,
    DDC_WINDOW,
    EGO_RADIUS,
    LK_STEPS,
    PROGRESS_THRESHOLD,
    STOPPED_SPEED,
    TTC_EPDMS_LAST_STEP,
    TTC_MOVING_SPEED,
    TTC_STEPS,
)
from rtw_drive.scoring.reference.map import _Map, _relative_angle_deg, ego_center, ego_corners, ego_polygon


def _areas(m: _Map, states: np.ndarray) -> list[dict]:
    """Per step: footprint, centre and the map flags."""
    areas = []
    for x, y, h, *_ in states:
        corners = ego_corners(x, y, h)
        cx, cy = ego_center(x, y, h)
        areas.append(
            {
                "corners": corners,
                "poly": Polygon(corners),
                "center": (cx, cy),
                "off_road": m.corners_off_road(corners),
                "in_intersection": m.in_intersection(cx, cy),
            }
        )
    return areas


def _multi_lane(m: _Map, area: dict) -> bool:
    """The "in several lanes" flag of one step, computed on first use (it is only needed for some contacts)."""
    if "multi_lane" not in area:
        area["multi_lane"] = m.in_multiple_lanes(area["corners"])
    return area["multi_lane"]


def _contact_value(m: _Map, agent: Agent, t: int, state: np.ndarray, area: dict, agent_poly: Polygon) -> float:
    """NC value of one contact: 1 (not at fault), 0 (at fault, road user) or 0.5 (at fault, static object)."""
    x, y, h, v = state[:4]
    static = agent.kind == "static"
    if abs(v) <= STOPPED_SPEED:
        return 1.0
    if static or abs(agent.states[t, 3]) <= STOPPED_SPEED:
        at_fault = True
    elif _relative_angle_deg(x, y, h, agent.states[t, 0], agent.states[t, 1]) > BEHIND_DEG:
        at_fault = False
    elif LineString([area["corners"][0], area["corners"][3]]).intersects(agent_poly):
        at_fault = True
    else:
        at_fault = area["off_road"] or _multi_lane(m, area)
    if not at_fault:
        return 1.0
    return 0.5 if static else 0.0


def _no_collision(scene: Scene, states: np.ndarray, areas: list[dict], m: _Map) -> float:
    nc = 1.0
    cleared: set[int] = set()  # agents after a not-at-fault contact (NAVSIM ignores them from then on)
    for t in range(N_STATES):
        for i, agent in enumerate(scene.agents):
            ap = m.agent_polys[i][t]
            if i in cleared or ap is None or not ap.intersects(areas[t]["poly"]):
                continue
            value = _contact_value(m, agent, t, states[t], areas[t], ap)
            if value == 1.0:
                cleared.add(i)
            nc = min(nc, value)
    return nc


def _ttc(scene: Scene, states: np.ndarray, areas: list[dict], m: _Map) -> tuple[float, float]:
    """(TTC over the 4 s, TTC over the 1 s window)."""
    ttc, ttc_window = 1.0, 1.0
    cleared: set[int] = set()  # agents after a harmless projected contact (NAVSIM ignores them from then on)
    for t in range(N_STATES):
        x, y, h, v = states[t, :4]
        if v < TTC_MOVING_SPEED:
            continue
        for k in TTC_STEPS:
            if t + k >= N_STATES:
                continue
            shift = v * k * DT
            mx, my = areas[t]["center"][0] + np.cos(h) * shift, areas[t]["center"][1] + np.sin(h) * shift
            moved = None
            for i, agent in enumerate(scene.agents):
                ap = m.agent_polys[i][t + k]
                if i in cleared or ap is None:
                    continue
                # boxes whose circumcircles are apart cannot touch
                if np.hypot(agent.states[t + k, 0] - mx, agent.states[t + k, 1] - my) > EGO_RADIUS + m.agent_radius[i]:
                    continue
                if moved is None:
                    moved = Polygon([(cx + np.cos(h) * shift, cy + np.sin(h) * shift) for cx, cy in areas[t]["corners"]])
                if not ap.intersects(moved):
                    continue
                angle = _relative_angle_deg(x, y, h, agent.states[t + k, 0], agent.states[t + k, 1])
                risky = areas[t]["off_road"] or areas[t]["in_intersection"] or _multi_lane(m, areas[t])
                if angle < AHEAD_DEG or (angle <= BEHIND_DEG and risky):
                    ttc = 0.0
                    if t <= TTC_EPDMS_LAST_STEP:
                        ttc_window = 0.0
                else:
                    cleared.add(i)
    return ttc, ttc_window


def _ddc(m: _Map, areas: list[dict]) -> float:
    steps = [0.0] * (N_STATES - 1)  # displacement ending at step t + 1
    for t in range(1, N_STATES):
        cx, cy = areas[t]["center"]
        if areas[t]["in_intersection"] or m.in_route_direction_lane(cx, cy):
            continue
        px, py = areas[t - 1]["center"]
        steps[t - 1] = float(np.hypot(cx - px, cy - py))
    worst = max(sum(steps[j : j + DDC_WINDOW]) for j in range(len(steps) - DDC_WINDOW + 1))
    if worst < DDC_OK:
        return 1.0
    return 0.5 if worst < DDC_BAD else 0.0


def _tlc(m: _Map, areas: list[dict]) -> float:
    for t in range(N_STATES):
        for light, poly in m.route_lights:
            if int(light.states[t]) == LIGHT_RED and areas[t]["poly"].intersects(poly):
                return 0.0
    return 1.0


def _lk(m: _Map, areas: list[dict]) -> float:
    run = 0
    for t in range(N_STATES):
        if areas[t]["in_intersection"]:
            continue
        run = run + 1 if m.far_from_centerlines(*areas[t]["center"]) else 0
        if run >= LK_STEPS:
            return 0.0
    return 1.0


def _progress(m: _Map, scene: Scene, areas: list[dict]) -> float:
    start = Point(ego_center(*scene.ego.pose))
    return max(0.0, float(m.route.project(Point(areas[-1]["center"])) - m.route.project(start)))


def score_states(scene: Scene, states: np.ndarray, m: _Map | None = None, light: bool = False) -> dict[str, float]:
    """Sub-scores of (41, 6) states that do not need the proposals or the past (all but EP, HC, EC), plus the
    raw progress; ``light``: only NC, DAC, DDC, TLC and progress (what the proposals need)."""
    m = _Map(scene) if m is None else m
    areas = _areas(m, states)
    out = {
        "nc": _no_collision(scene, states, areas, m),
        "dac": 0.0 if any(a["off_road"] for a in areas) else 1.0,
        "ddc": _ddc(m, areas),
        "tlc": _tlc(m, areas),
        "progress": _progress(m, scene, areas),
    }
    if not light:
        out["ttc"], out["ttc_epdms"] = _ttc(scene, states, areas, m)
        out["comfort"] = float(is_comfortable(state_comfort_signals(states)))
        out["lk"] = _lk(m, areas)
    return out


def _ep(progress: float, best: float, multiplier: float) -> float:
    if multiplier == 0:
        return 0.0
    denom = max(best, progress)
    if denom <= PROGRESS_THRESHOLD:
        return 1.0
    return progress / denom


def _footprint_collisions(m: _Map, poses_world: np.ndarray) -> list[bool]:
    """Per plan waypoint (8): does the footprint at that rear-axle pose overlap an agent at that time?"""
    out = []
    for k in range(N_PLAN):
        poly = ego_polygon(*poses_world[k])
        polys = [p[(k + 1) * PLAN_STEP] for p in m.agent_polys]
        out.append(any(p is not None and p.intersects(poly) for p in polys))
    return out


def open_loop(scene: Scene, plan: np.ndarray, m: _Map | None = None) -> dict[str, float]:
    """L2 and collision at 1, 2, 3 s in both conventions, and the endpoint L1 distance d_E."""
    m = _Map(scene) if m is None else m
    plan = np.asarray(plan, dtype=np.float64)
    human = scene.human_plan
    err = [float(np.hypot(plan[k, 0] - human[k, 0], plan[k, 1] - human[k, 1])) for k in range(N_PLAN)]
    col = _footprint_collisions(m, scene.plan_to_world(plan))
    valid = [not c for c in _footprint_collisions(m, scene.human_states[PLAN_STEP::PLAN_STEP, :3])]
    out: dict[str, float] = {}
    for sec in (1, 2, 3):
        k = 2 * sec  # waypoints up to `sec` seconds
        kept = [float(col[j]) for j in range(k) if valid[j]]
        values = {
            "uniad": (err[k - 1], float(col[k - 1]) if valid[k - 1] else 0.0, float(valid[k - 1])),
            "stp3": (float(np.mean(err[:k])), float(np.mean(kept)) if kept else 0.0, float(bool(kept))),
        }
        for conv, (l2, collision, ok) in values.items():
            out[f"l2_{sec}s_{conv}"] = l2
            out[f"collision_{sec}s_{conv}"] = collision
            out[f"collision_{sec}s_valid_{conv}"] = ok
        out[f"l2_{sec}s"], out[f"collision_{sec}s"], out[f"collision_{sec}s_valid"] = values["uniad"]
    out["endpoint_l1"] = float(abs(plan[-1, 0] - human[-1, 0]) + abs(plan[-1, 1] - human[-1, 1]))
    return out
