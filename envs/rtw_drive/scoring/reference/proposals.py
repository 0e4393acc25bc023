"""PDM-Closed's reference trajectory for EP (docs/scoring.md section 4), one proposal at a time.

:func:`pdm_closed` builds the 15 proposals (the route centreline and its -1 m / +1 m offsets, each driven by IDM
at 0.2 ... 1.0 times the starting lane's speed limit against a constant-velocity forecast of the scene), tracks
and scores them against that forecast, and returns the first best one. Given ``proposals`` skips the
generation and runs only the selection on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString, Point
from shapely.ops import substring

from rtw_drive.scenes.scene import Lane, Scene
from rtw_drive.scoring.reference.constants import (
    DEFAULT_SPEED_LIMIT,
    DT,
    EGO_LENGTH,
    EGO_WIDTH,
    IDM_EXPONENT,
    IDM_HEADWAY,
    IDM_MAX_ACCEL,
    IDM_MAX_DECEL,
    IDM_MIN_GAP,
    LATERAL_OFFSETS,
    LEADER_UPDATE,
    N_STATES,
    SPEED_FRACTIONS,
    TRAJECTORY_STEPS,
)
from rtw_drive.scoring.reference.map import SceneMap, ego_center, ego_polygon, line_position
from rtw_drive.scoring.reference.observation import Observation, forecast_observation
from rtw_drive.scoring.reference.subscores import score_together
from rtw_drive.scoring.reference.tracking import ego_start


# ---------------------------------------------------------------------------------------------- paths
def discrete_path(points: np.ndarray) -> np.ndarray:
    """(N, 3) poses of a polyline: each vertex with the heading of the segment leaving it (the last vertex that
    of the last segment)."""
    p = np.asarray(points, dtype=np.float64)
    seg = np.arctan2(np.diff(p[:, 1]), np.diff(p[:, 0]))
    return np.column_stack([p, np.append(seg, seg[-1])])


class Path:
    """A path of poses with arc-length interpolation, as PDM-Closed's path: positions and the unwrapped heading
    linear in arc length between vertices, positions clipped to [1e-5, length]."""

    def __init__(self, poses: np.ndarray):
        self.poses = np.asarray(poses, dtype=np.float64).copy()
        self.poses[:, 2] = np.unwrap(self.poses[:, 2])
        seg = np.hypot(np.diff(self.poses[:, 0]), np.diff(self.poses[:, 1]))
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.line = LineString(self.poses[:, :2])
        self.length = float(self.s[-1])

    def pose(self, s: float) -> np.ndarray:
        s = float(np.clip(s, 1e-5, self.length))
        out = np.array([np.interp(s, self.s, self.poses[:, k]) for k in range(3)])
        out[2] = np.arctan2(np.sin(out[2]), np.cos(out[2]))
        return out

    def project(self, x: float, y: float) -> float:
        return line_position(self.line, x, y)

    def ahead(self, start: float, end: float) -> LineString:
        """The vertices between arc lengths ``start`` and ``end`` (clipped to the path); shapely's substring where
        fewer than two vertices fall inside."""
        start, end = float(np.clip(start, 0.0, self.length)), float(np.clip(end, 0.0, self.length))
        inside = (start <= self.s) & (self.s <= end)
        if inside.sum() > 1:
            return LineString(self.poses[inside, :2])
        return substring(self.line, start, end)


def offset_path(poses: np.ndarray, offset: float) -> np.ndarray:
    """Each pose moved by ``offset`` to its left (negative: right), heading kept."""
    out = np.asarray(poses, dtype=np.float64).copy()
    out[:, 0] += np.cos(out[:, 2] + np.pi / 2) * offset
    out[:, 1] += np.sin(out[:, 2] + np.pi / 2) * offset
    return out


# ---------------------------------------------------------------------------------------------- starting lane
def starting_lane(scene: Scene, m: SceneMap) -> Lane:
    """The lane PDM-Closed starts from: among the on-route lanes whose polygon holds the rear axle (boundary
    included), the one with the smallest heading error at its centreline vertex nearest the rear axle; else the
    first on-route lane (route order) that holds the box centre; else the on-route lane nearest the footprint."""
    by_id = scene.lane_by_id
    x, y, h = (float(v) for v in scene.ego.pose)
    rear = Point(x, y)
    candidates, errors = [], []
    for lane_id in m.route_ids:
        if not m.poly_by_id[lane_id].intersects(rear):
            continue
        path = discrete_path(by_id[lane_id].centerline)
        k = int(np.argmin(np.hypot(path[:, 0] - x, path[:, 1] - y)))
        candidates.append(by_id[lane_id])
        errors.append(abs(np.arctan2(np.sin(path[k, 2] - h), np.cos(path[k, 2] - h))))
    if candidates:
        return candidates[int(np.argmin(errors))]
    center, footprint = Point(*ego_center(x, y, h)), ego_polygon(x, y, h)
    best, best_d = None, np.inf
    for lane_id in m.route_ids:
        poly = m.poly_by_id[lane_id]
        if poly.contains(center):
            return by_id[lane_id]
        d = poly.distance(footprint)
        if d < best_d:
            best, best_d = by_id[lane_id], d
    return best


# ---------------------------------------------------------------------------------------------- IDM
def _idm_step(progress: float, speed: float, lead_progress: float, lead_speed: float, lead_rear: float,
              target: float) -> tuple[float, float]:  # fmt: skip
    """One forward-Euler IDM step; the acceleration clipped to [-3.0, 1.5], the speed not clipped."""
    s_star = IDM_MIN_GAP + speed * IDM_HEADWAY + speed * (speed - lead_speed) / (2.0 * np.sqrt(IDM_MAX_ACCEL * IDM_MAX_DECEL))
    gap = max(lead_progress - progress - lead_rear, IDM_MIN_GAP)
    accel = IDM_MAX_ACCEL * (1.0 - (speed / target) ** IDM_EXPONENT - (s_star / gap) ** 2)
    accel = float(np.clip(accel, -IDM_MAX_DECEL, IDM_MAX_ACCEL))
    return progress + DT * speed, speed + DT * accel


def _leader_speed(obs: Observation, key: str, ego_heading: float) -> float:
    """The leader's speed along the ego heading: |v| cos(heading difference) as forecast from t = 0 (0 for
    static objects and red lights)."""
    obj = obs.objects[key]
    if obj.is_red_light or obj.kind == "static":
        return 0.0
    rel = np.arctan2(np.sin(obj.heading - ego_heading), np.cos(obj.heading - ego_heading))
    return abs(obj.speed) * float(np.cos(rel))


def idm_proposals(path: Path, obs: Observation, speed: float, start: np.ndarray, targets: list[float],
                  max_target: float) -> list[np.ndarray]:  # fmt: skip
    """The IDM proposals along one path, one per target speed: (41, 3) poses each.

    IDM starts at the projection of the rear axle with the ego's speed. The leader is chosen at even steps and
    kept at odd ones: among the forecast objects touching the corridor (the path ahead for 5 s at the highest
    target speed, widened to the ego width) whose centre projects ahead of the ego, the one nearest to the ego
    box (at its previous path pose); with none, the path's end less half the ego length. At the first step no
    leader has been chosen yet: IDM reads a standing obstacle at its 1 m minimum gap.

    As in NAVSIM, the proposals of one path share a single leader record per step, filled proposal by proposal
    in target-speed order, so a field a proposal does not set keeps the previous proposal's value: a proposal
    with nothing ahead keeps the previous proposal's leader speed, and one whose leader is a red light keeps the
    previous speed and rear length.
    """
    s0 = path.project(float(start[0]), float(start[1]))
    corridor = path.ahead(s0, s0 + abs(max_target) * TRAJECTORY_STEPS * DT).buffer(EGO_WIDTH / 2.0, cap_style="square")
    n = len(targets)
    progress = [[s0] for _ in range(n)]
    velocity = [[float(speed)] for _ in range(n)]
    poses = [[path.pose(s0)] for _ in range(n)]
    leads = [[0.0, 0.0, 0.0] for _ in range(n)]  # progress, speed, rear length: nothing chosen before step 2
    for t in range(1, N_STATES):
        if t % LEADER_UPDATE == 0:
            candidates = []
            for key, poly in obs.at(t).items():
                if key not in obs.ignored and poly.intersects(corridor):
                    candidates.append((key, poly, path.project(poly.centroid.x, poly.centroid.y)))
            shared = [0.0, 0.0, 0.0]
            for j in range(n):
                ego_s = progress[j][t - 1]
                ahead = [(key, poly) for key, poly, s in candidates if s > ego_s]
                if ahead:
                    ex, ey, eh = poses[j][t - 1]
                    footprint = ego_polygon(ex, ey, eh)
                    dists = [footprint.distance(poly) for _, poly in ahead]
                    k = int(np.argmin(dists))
                    shared[0] = ego_s + dists[k]
                    if not obs.objects[ahead[k][0]].is_red_light:
                        shared[1] = _leader_speed(obs, ahead[k][0], eh)
                else:
                    shared[0], shared[2] = path.line.length, EGO_LENGTH / 2.0
                leads[j] = list(shared)
        for j, target in enumerate(targets):
            s, v = _idm_step(progress[j][t - 1], velocity[j][t - 1], *leads[j], target)
            progress[j].append(s)
            velocity[j].append(v)
            poses[j].append(path.pose(s))
    return [np.array(p) for p in poses]


# ---------------------------------------------------------------------------------------------- PDM-Closed
@dataclass
class PDMClosedResult:
    """PDM-Closed's outcome for one scene: its proposals (15, 41, 3), the chosen index and its poses (41, 3)."""

    proposals: np.ndarray
    choice: int
    scores: np.ndarray
    starting_lane: int | None = None
    speed_limit: float | None = None

    @property
    def poses(self) -> np.ndarray:
        return self.proposals[self.choice]


def make_proposals(scene: Scene, m: SceneMap, obs: Observation) -> tuple[np.ndarray, Lane, float]:
    """The 15 proposals in PDM-Closed's order: the centreline at 0.2 ... 1.0 times the speed limit, then the
    -1 m offset (right), then the +1 m offset (left)."""
    lane = starting_lane(scene, m)
    limit = DEFAULT_SPEED_LIMIT if lane is None or lane.speed_limit is None else float(lane.speed_limit)
    targets = [f * limit for f in SPEED_FRACTIONS]
    center = discrete_path(scene.route_centerline)
    out = []
    for offset in LATERAL_OFFSETS:
        path = Path(center if offset == 0.0 else offset_path(center, offset))
        out += idm_proposals(path, obs, scene.ego.speed, scene.ego.pose, targets, max(targets))
    return np.array(out), lane, limit


def pdm_closed(scene: Scene, version: str = "pdms", navsim_compat: bool = True, proposals: np.ndarray | None = None,
               m: SceneMap | None = None, route_lanes: str | None = None) -> PDMClosedResult:  # fmt: skip
    """PDM-Closed's reference for ``version`` ("pdms": v1.1 selection by PDMS; "epdms": v2, by EPDMS without EC).

    :param proposals: (K, 41, 3) world-frame reference poses to select among instead of PDM-Closed's own
    :param m: the scene's map, if already built
    :param route_lanes: which lanes are on route (starting lane, red lights, DDC): "roadblocks" or "listed";
        None: ``m``'s, or "roadblocks" without ``m``
    """
    if m is None:
        m = SceneMap(scene, "roadblocks" if route_lanes is None else route_lanes)
    elif route_lanes is not None and route_lanes != m.route_lanes:
        raise ValueError(f"route_lanes={route_lanes!r} differs from the map's route_lanes={m.route_lanes!r}")
    obs = forecast_observation(scene, m)
    lane, limit = None, None
    if proposals is None:
        proposals, lane_obj, limit = make_proposals(scene, m, obs)
        lane = None if lane_obj is None else lane_obj.id
    proposals = np.asarray(proposals, dtype=np.float64)
    scores = score_together(m, obs, proposals, ego_start(scene, navsim_compat), version, navsim_compat)
    return PDMClosedResult(proposals, int(np.argmax(scores)), scores, lane, limit)
