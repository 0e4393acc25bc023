"""The sub-scores of docs/scoring.md section 3 on one trajectory's 41 tracked states, step by step, and the
open-loop scores of sections 6 and 7.

Each sub-score reads the per-step geometry (:class:`Step`), the scene's map
(:class:`~rtw_drive.scoring.reference.map.SceneMap`) and an :class:`~rtw_drive.scoring.reference.observation.Observation`
(the scene's real future, or PDM-Closed's forecast of it). :func:`trajectory_subscores` gathers those of one
version (PDMS: NAVSIM v1.1; EPDMS: NAVSIM v2); :func:`score_together` scores trajectories the way PDM-Closed
selects among them (EP normalised among them).
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import LineString, Point, Polygon

from rtw_drive.scenes.scene import Scene
from rtw_drive.scoring.reference import aggregates
from rtw_drive.scoring.reference.comfort import comfort, history_comfort
from rtw_drive.scoring.reference.constants import (
    AGENT_KINDS_AT_FAULT_ZERO,
    AHEAD_DEG,
    BEHIND_DEG,
    DDC_BAD,
    DDC_OK,
    DDC_WINDOW,
    DT,
    LK_DISTANCE,
    LK_STEPS,
    N_PLAN,
    PLAN_STEP,
    STOPPED_SPEED,
    TTC_LAST_STEP,
    TTC_MOVING_SPEED,
    TTC_STEPS,
)
from rtw_drive.scoring.reference.map import SceneMap, agent_polygon, ego_center, ego_corners, ego_polygon, relative_angle
from rtw_drive.scoring.reference.observation import Observation
from rtw_drive.scoring.reference.tracking import HEADING, SPEED, InitialState, X, Y, track

AHEAD, BEHIND = np.deg2rad(AHEAD_DEG), np.deg2rad(BEHIND_DEG)


class Step:
    """The ego at one tracked state: footprint, box centre and the map flags (the costlier ones on first use)."""

    def __init__(self, m: SceneMap, state: np.ndarray, index: int):
        self.m = m
        self.index = index
        self.x, self.y, self.heading, self.speed = (float(v) for v in state[[X, Y, HEADING, SPEED]])
        self.corners = ego_corners(self.x, self.y, self.heading)
        self.polygon = Polygon(self.corners)
        self.center = ego_center(self.x, self.y, self.heading)
        self.off_road = m.off_road(self.corners)
        self._several_lanes: bool | None = None

    @property
    def several_lanes(self) -> bool:
        if self._several_lanes is None:
            self._several_lanes = self.m.in_several_lanes(self.corners)
        return self._several_lanes

    def angle_to(self, point: Point) -> float:
        """Angle between the ego heading and the direction from the rear axle to ``point`` (NaN if they coincide)."""
        return relative_angle(self.x, self.y, self.heading, point.x, point.y)


def steps_of(m: SceneMap, states: np.ndarray) -> list[Step]:
    return [Step(m, s, t) for t, s in enumerate(states)]


def no_collision(steps: list[Step], obs: Observation) -> float:
    """NC: the minimum over the at-fault contacts (0 with a road user, 0.5 with a static object); an object is
    ignored for the rest of the plan after a contact that is not the ego's fault. Rules in order: ego stopped
    (not at fault); object stopped when first seen (at fault); object behind, > 150 degrees (not at fault); the
    ego's front edge touches it (at fault); else at fault only in several lanes or off the drivable area."""
    nc = 1.0
    ignored = set(obs.ignored)
    for step in steps:
        for key, poly in obs.at(step.index).items():
            obj = obs.objects[key]
            if obj.is_red_light or key in ignored or not poly.intersects(step.polygon):
                continue
            if abs(step.speed) <= STOPPED_SPEED:
                at_fault = False
            elif obj.stopped:
                at_fault = True
            elif step.angle_to(poly.centroid) > BEHIND:
                at_fault = False
            elif LineString([step.corners[0], step.corners[3]]).intersects(poly):
                at_fault = True
            else:
                at_fault = step.several_lanes or step.off_road
            if at_fault:
                nc = min(nc, 0.0 if obj.kind in AGENT_KINDS_AT_FAULT_ZERO else 0.5)
            else:
                ignored.add(key)
    return nc


def drivable_area(steps: list[Step]) -> float:
    """DAC: 0 if at some step a footprint corner lies in no drivable polygon."""
    return 0.0 if any(s.off_road for s in steps) else 1.0


def driving_direction(steps: list[Step], m: SceneMap, skip_intersections: bool) -> float:
    """DDC: the box centre's displacement into step t counts when the centre is in no on-route lane or
    connector (and, for v2, in no intersection polygon); the largest sum over 11 consecutive displacements
    decides (< 2 m: 1, < 6 m: 0.5, else 0)."""
    counted = [0.0] * len(steps)
    for t in range(1, len(steps)):
        cx, cy = steps[t].center
        if m.in_route_lane(cx, cy) or (skip_intersections and m.in_intersection(cx, cy)):
            continue
        px, py = steps[t - 1].center
        counted[t] = float(np.hypot(cx - px, cy - py))
    worst = max(sum(counted[max(0, t - DDC_WINDOW) : t + 1]) for t in range(len(steps)))
    if worst < DDC_OK:
        return 1.0
    return 0.5 if worst < DDC_BAD else 0.0


def traffic_light(steps: list[Step], obs: Observation) -> float:
    """TLC: 0 if the footprint touches a red connector of the observation at some step (nothing ignored)."""
    for step in steps:
        for key, poly in obs.at(step.index).items():
            if obs.objects[key].is_red_light and poly.intersects(step.polygon):
                return 0.0
    return 1.0


def time_to_collision(steps: list[Step], obs: Observation, m: SceneMap, last_step: int) -> float:
    """TTC over steps 0 ... ``last_step``: at each step where the ego moves, its footprint moved along its
    heading by |speed| * dt (dt = 0, 0.3, 0.6, 0.9 s) meets the objects of step t + dt. A hit is 0 if the
    object is ahead (< 30 degrees), or not behind (<= 150 degrees) while the ego is in several lanes, off the
    drivable area or has its rear axle in an intersection; any other hit ignores the object from then on."""
    ignored = set(obs.ignored)
    for step in steps[: last_step + 1]:
        speed = abs(step.speed)
        if speed < TTC_MOVING_SPEED:
            continue
        c, s = np.cos(step.heading), np.sin(step.heading)
        risky = None
        for k in TTC_STEPS:
            shift = speed * k * DT
            moved = Polygon([(x + c * shift, y + s * shift) for x, y in step.corners])
            for key, poly in obs.at(step.index + k).items():
                if obs.objects[key].is_red_light or key in ignored or not poly.intersects(moved):
                    continue
                angle = step.angle_to(poly.centroid)
                if risky is None:
                    risky = step.several_lanes or step.off_road or m.in_intersection(step.x, step.y)
                if angle < AHEAD or (risky and not angle > BEHIND):
                    return 0.0
                ignored.add(key)
    return 1.0


def lane_keeping(steps: list[Step], m: SceneMap) -> float:
    """LK: 0 if the box centre is more than 0.5 m from the route centreline at 20 consecutive counted steps;
    steps with the centre in an intersection polygon are not counted and do not reset the count."""
    run = 0
    for step in steps:
        cx, cy = step.center
        if m.in_intersection(cx, cy):
            continue
        run = run + 1 if m.route_distance(cx, cy) > LK_DISTANCE else 0
        if run >= LK_STEPS:
            return 0.0
    return 1.0


def progress(steps: list[Step], m: SceneMap) -> float:
    """Raw progress (m): arc length along the route centreline between the box centre's projections at t = 0
    and at 4 s, clipped at 0."""
    return max(0.0, m.route_position(*steps[-1].center) - m.route_position(*steps[0].center))


def trajectory_subscores(m: SceneMap, obs: Observation, states: np.ndarray, version: str,
                         history: np.ndarray | None = None) -> dict[str, float]:  # fmt: skip
    """The sub-scores of one tracked trajectory that need no other trajectory (all but EP and EC), and its raw
    ``progress``. ``"pdms"`` (NAVSIM v1.1): nc, dac, ttc (0 ... 4.0 s), comfort, ddc (v1.1's, without the
    intersection rule); ``"epdms"`` (v2): nc, dac, ddc, tlc, ttc (0 ... 3.1 s), lk, hc (with ``history``, the
    14 past states; 1 without)."""
    steps = steps_of(m, states)
    out = {
        "nc": no_collision(steps, obs),
        "dac": drivable_area(steps),
        "ttc": time_to_collision(steps, obs, m, TTC_LAST_STEP[version]),
        "progress": progress(steps, m),
    }
    if version == "pdms":
        out["comfort"] = comfort(states)
        out["ddc"] = driving_direction(steps, m, skip_intersections=False)
    else:
        out["ddc"] = driving_direction(steps, m, skip_intersections=True)
        out["tlc"] = traffic_light(steps, obs)
        out["lk"] = lane_keeping(steps, m)
        out["hc"] = history_comfort(states, history)
    return out


def score_together(m: SceneMap, obs: Observation, poses: np.ndarray, start: InitialState, version: str,
                   navsim_compat: bool = True) -> np.ndarray:  # fmt: skip
    """PDM-Closed's selection score of each of (K, 41, 3) reference poses, tracked from ``start`` and scored on
    ``obs`` together (EP normalised among them, section 4): PDMS (v1.1) or EPDMS without EC (v2, no history)."""
    subs = [trajectory_subscores(m, obs, track(p, start, navsim_compat), version) for p in poses]
    eps = aggregates.ego_progress([s["progress"] for s in subs], [aggregates.multiplier(s, version) for s in subs],
                                  version, navsim_compat)  # fmt: skip
    out = []
    for sub, ep in zip(subs, eps, strict=True):
        sub["ep"] = ep
        out.append(aggregates.pdms(sub) if version == "pdms" else aggregates.epdms(sub, ec_available=False))
    return np.array(out)


# ---------------------------------------------------------------------------------------------- sections 6, 7
def footprint_collisions(scene: Scene, poses_world: np.ndarray) -> list[bool]:
    """Per plan waypoint (8): does the (untracked) footprint at that rear-axle pose overlap an agent box present
    at that time? Agents touching the ego at t = 0 are left out."""
    ego0 = ego_polygon(*scene.ego.pose)
    agents = [a for a in scene.agents if not (bool(a.valid[0]) and agent_polygon(a, 0).intersects(ego0))]
    out = []
    for k, pose in enumerate(poses_world):
        poly = ego_polygon(*pose)
        boxes = [agent_polygon(a, (k + 1) * PLAN_STEP) for a in agents]
        out.append(any(b is not None and b.intersects(poly) for b in boxes))
    return out


def open_loop(scene: Scene, plan: np.ndarray) -> dict[str, float]:
    """L2 and collision at 1, 2, 3 s in both conventions (section 6), and the endpoint distance d_E (section 7).

    "uniad": the value at that time; "stp3": the mean over the waypoints up to it. A waypoint at which the human
    footprint overlaps an agent is left out: ``collision_{t}s_valid`` is 0 and the uniad value 0; stp3 averages
    the valid waypoints up to t (0 and not valid if none). The unsuffixed keys are the uniad ones.
    """
    plan = np.asarray(plan, dtype=np.float64)
    human = scene.human_plan
    err = [float(np.hypot(plan[k, 0] - human[k, 0], plan[k, 1] - human[k, 1])) for k in range(N_PLAN)]
    col = footprint_collisions(scene, scene.plan_to_world(plan))
    valid = [not c for c in footprint_collisions(scene, scene.human_states[PLAN_STEP::PLAN_STEP, :3])]
    out: dict[str, float] = {}
    for sec in (1, 2, 3):
        k = 2 * sec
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
