"""Section 4: the 15 PDM-Closed style proposals (IDM along the route and its +-1 m offsets, tracked from the
ego) and the best safe progress among them, EP's denominators.
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import LineString, Point

from rtw_drive.scenes.scene import DT, LIGHT_RED, N_STATES, Scene
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_WIDTH
from rtw_drive.scoring.reference.constants import (
    DEFAULT_SPEED_LIMIT,
    IDM_ACCEL,
    IDM_DECEL,
    IDM_EXPONENT,
    IDM_FRACTIONS,
    IDM_HEADWAY,
    IDM_MIN_GAP,
    IDM_OFFSETS,
    PATH_EXTENSION,
    _wrap,
)
from rtw_drive.scoring.reference.map import _Map, _offset_vertices
from rtw_drive.scoring.reference.subscores import score_states
from rtw_drive.scoring.reference.tracking import track_poses


def _speed_limit(scene: Scene) -> float:
    """Speed limit of the route lane whose centreline is nearest the ego rear axle (15 m/s if unknown)."""
    by_id = scene.lane_by_id
    ego = Point(scene.ego.pose[:2])
    best, best_d = None, np.inf
    for lane_id in scene.route_lane_ids:
        d = LineString(by_id[lane_id].centerline).distance(ego)
        if d < best_d:
            best, best_d = by_id[lane_id], d
    if best is None or best.speed_limit is None:
        return DEFAULT_SPEED_LIMIT
    return float(best.speed_limit)


class _PathLine:
    """A polyline with arc-length position, heading (1 m chord) and projection."""

    def __init__(self, points: np.ndarray):
        self.points = np.asarray(points, dtype=np.float64)
        self.line = LineString(self.points)
        seg = [float(np.hypot(*(b - a))) for a, b in zip(self.points[:-1], self.points[1:], strict=True)]
        self.s = np.concatenate([[0.0], np.cumsum(seg)])

    def xy(self, s: float) -> tuple[float, float]:
        return float(np.interp(s, self.s, self.points[:, 0])), float(np.interp(s, self.s, self.points[:, 1]))

    def heading(self, s: float) -> float:
        (ax, ay), (bx, by) = self.xy(s - 0.5), self.xy(s + 0.5)
        return float(np.arctan2(by - ay, bx - ax))

    def project(self, x: float, y: float) -> float:
        return float(self.line.project(Point(x, y)))


def _proposal_path(scene: Scene, offset: float) -> _PathLine:
    """The route centreline (deduplicated), offset laterally by ``offset`` (left positive), extended by 1 km."""
    route = np.asarray(scene.route_centerline, dtype=np.float64)
    pts = [route[0]]
    for p in route[1:]:
        if np.hypot(*(p - pts[-1])) > 1e-6:
            pts.append(p)
    base = np.array(pts)
    if len(base) < 2:
        base = np.stack([scene.ego.pose[:2], scene.ego.pose[:2] + np.array([1e-3, 0.0])])
    if offset != 0.0:
        base = np.array(_offset_vertices(base, np.full(len(base), offset)))
    d0 = (base[1] - base[0]) / max(np.hypot(*(base[1] - base[0])), 1e-9)
    d1 = (base[-1] - base[-2]) / max(np.hypot(*(base[-1] - base[-2])), 1e-9)
    return _PathLine(np.vstack([base[0] - PATH_EXTENSION * d0, base, base[-1] + PATH_EXTENSION * d1]))


def _base_to_path(base: _PathLine, path: _PathLine, s: float) -> float:
    """Arc length on ``path`` (an offset of ``base``, vertex for vertex) of the point at arc length ``s`` on ``base``."""
    for i in range(len(base.s) - 1):
        if base.s[i] <= s < base.s[i + 1] or i == len(base.s) - 2:
            u = (s - base.s[i]) / max(base.s[i + 1] - base.s[i], 1e-12)
            return float(path.s[i] + u * (path.s[i + 1] - path.s[i]))
    raise ValueError("empty path")


def _obstacles_at(scene: Scene, path: _PathLine, base: _PathLine, t: int) -> list[tuple[float, float, float]]:
    """(arc position of the centre, of the rear extent, speed along the path) of each obstacle at step ``t``."""
    out = []
    for agent in scene.agents:
        if not bool(agent.valid[t]):
            continue
        x, y, h, v = agent.states[t]
        s_c = path.project(x, y)
        fx, fy = path.xy(s_c)
        rel = _wrap(h - path.heading(s_c))
        half_lat = 0.5 * (agent.length * abs(np.sin(rel)) + agent.width * abs(np.cos(rel)))
        half_lon = 0.5 * (agent.length * abs(np.cos(rel)) + agent.width * abs(np.sin(rel)))
        if np.hypot(x - fx, y - fy) - half_lat <= EGO_WIDTH / 2:
            out.append((s_c, s_c - half_lon, max(v * np.cos(rel), 0.0)))
    by_id = scene.lane_by_id
    route_ids = set(scene.route_lane_ids)
    for light in scene.traffic_lights:
        lane = by_id.get(light.lane_id)
        if lane is None or not lane.is_connector or lane.id not in route_ids or int(light.states[t]) != LIGHT_RED:
            continue
        # the stop point is found on the route and carried over to the offset path vertex by vertex (projecting
        # it onto an offset path is ill-conditioned at the start of a turn)
        s_stop = _base_to_path(base, path, base.project(*np.asarray(lane.centerline)[0]))
        out.append((s_stop, s_stop, 0.0))
    return out


def _idm_positions(obstacles: list[list[tuple[float, float, float]]], speed: float, s0: float, target: float) -> list[float]:
    """Arc positions of the IDM proposal at the 41 steps, from the obstacles of each step."""
    s, v = s0, max(float(speed), 0.0)
    out = []
    for t in range(N_STATES):
        out.append(s)
        if t == N_STATES - 1:
            break
        front = s + EGO_FRONT
        gap, lead_v = np.inf, 0.0
        for s_c, s_rear, v_obs in obstacles[t]:
            if s_c > front and s_rear - front < gap:
                gap, lead_v = s_rear - front, v_obs
        free = 1.0 - (v / max(target, 1e-3)) ** IDM_EXPONENT
        interaction = 0.0
        if np.isfinite(gap):
            s_star = IDM_MIN_GAP + max(0.0, v * IDM_HEADWAY + v * (v - lead_v) / (2.0 * np.sqrt(IDM_ACCEL * IDM_DECEL)))
            interaction = (s_star / max(gap, 0.1)) ** 2
        acc = IDM_ACCEL * (free - interaction)
        s = s + v * DT
        v = max(v + acc * DT, 0.0)
    return out


def reference_proposals(scene: Scene) -> list[np.ndarray]:
    """The 15 PDM-Closed style proposals (SCORING.md section 4), tracked from the ego: (41, 6) states each.

    Order: for each lateral offset (0, +1, -1 m), the speed fractions 0.2 ... 1.0 of the speed limit.
    """
    limit = _speed_limit(scene)
    base = _proposal_path(scene, 0.0)
    out = []
    for offset in IDM_OFFSETS:
        path = _proposal_path(scene, offset)
        s0 = path.project(*scene.ego.pose[:2])
        obstacles = [_obstacles_at(scene, path, base, t) for t in range(N_STATES)]
        for frac in IDM_FRACTIONS:
            positions = _idm_positions(obstacles, scene.ego.speed, s0, frac * limit)
            poses = np.array([[*path.xy(s), path.heading(s)] for s in positions])
            ego = scene.ego
            out.append(track_poses(poses, ego.speed, ego.acceleration, ego.yaw_rate, start_pose=ego.pose))
    return out


def best_proposal_progress(scene: Scene, m: _Map | None = None) -> tuple[float, float]:
    """(best PDMS-safe, best EPDMS-safe) proposal progress: EP's denominators."""
    m = _Map(scene) if m is None else m
    best_pdms, best_epdms = 0.0, 0.0
    for states in reference_proposals(scene):
        sc = score_states(scene, states, m, light=True)
        if sc["nc"] > 0 and sc["dac"] > 0:
            best_pdms = max(best_pdms, sc["progress"])
            if sc["ddc"] > 0 and sc["tlc"] > 0:
                best_epdms = max(best_epdms, sc["progress"])
    return best_pdms, best_epdms
