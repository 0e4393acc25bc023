"""PDM-Closed style reference proposals for EP (SCORING.md section 4).

15 proposals: the route centreline and its +-1 m lateral offsets (left positive), each driven along the
path by an IDM longitudinal controller with a target speed of 0.2, 0.4, 0.6, 0.8 and 1.0 times the
speed limit (IDM: minimum gap 1 m, time headway 1.5 s, maximum acceleration 1.5 m/s^2, comfortable
deceleration 3.0 m/s^2, exponent 4; 15 m/s where no limit is known). The result is a 10 Hz reference
(41 rear-axle poses) that the scorer tracks (section 2) and scores like a plan, once per scene.

Interpretations (written down because SCORING.md leaves them open):

- speed limit: that of the route lane whose centreline is nearest the ego's rear axle at t = 0;
- the IDM starts at the projection of the ego's rear axle onto each path with the ego's speed; the path
  is extended by 1 km straight past the route's end so that the proposal does not stop there;
- leaders: at each step, every valid agent whose box centre projects ahead of the ego's front bumper on
  the path and whose box reaches within half the ego width of the path (lateral distance minus the box's
  lateral half-extent) is an obstacle; the gap is the arc-length distance from the front bumper to the
  box's rear extent, the leader speed the agent speed along the path (>= 0). The nearest obstacle leads;
- a red light (state 2) of an on-route lane connector is a standing obstacle at the connector's first
  centreline point (located on the route centreline and carried over to the offset paths vertex by vertex:
  projecting it onto an offset path is ill-conditioned where the route starts to turn, and broke the
  invariance of EP to moving the whole scene), while it is red and only if the ego's front bumper has not
  passed it at that step;
- integration: forward Euler at 0.1 s, speed clipped at 0, gaps below 0.1 m treated as 0.1 m.
"""

from __future__ import annotations

import numpy as np
import shapely

from rtw_drive.scenes.scene import LIGHT_RED, N_STATES, Scene
from rtw_drive.scenes.vehicle import EGO_FRONT
from rtw_drive.scoring.geometry import EGO_HALF_WIDTH, _offset_polyline, wrap_angle

SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
LATERAL_OFFSETS = (0.0, 1.0, -1.0)
DEFAULT_SPEED_LIMIT = 15.0
IDM_MIN_GAP = 1.0
IDM_HEADWAY = 1.5
IDM_MAX_ACCEL = 1.5
IDM_DECEL = 3.0
IDM_EXPONENT = 4.0
DT = 0.1
EXTENSION = 1000.0


def route_speed_limit(scene: Scene) -> float:
    """Speed limit of the route lane nearest the ego (15 m/s if unknown)."""
    lanes = scene.lane_by_id
    ego = shapely.Point(*scene.ego.pose[:2])
    best, best_d = None, np.inf
    for lane_id in scene.route_lane_ids:
        lane = lanes[lane_id]
        d = shapely.distance(shapely.LineString(np.asarray(lane.centerline)), ego)
        if d < best_d:
            best, best_d = lane, d
    if best is None or best.speed_limit is None:
        return DEFAULT_SPEED_LIMIT
    return float(best.speed_limit)


def _extend(path: np.ndarray) -> np.ndarray:
    d_end = path[-1] - path[-2]
    d_end = d_end / max(np.hypot(*d_end), 1e-9)
    d_start = path[1] - path[0]
    d_start = d_start / max(np.hypot(*d_start), 1e-9)
    return np.concatenate([[path[0] - EXTENSION * d_start], path, [path[-1] + EXTENSION * d_end]])


def _dedupe(path: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.hypot(*np.diff(path, axis=0).T) > 1e-6])
    return path[keep]


class _Path:
    """A polyline with arc-length lookups."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = points
        self.line = shapely.LineString(points)
        self.s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])

    def xy(self, s: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])], axis=-1)

    def heading(self, s: np.ndarray) -> np.ndarray:
        a, b = self.xy(s - 0.5), self.xy(s + 0.5)
        return np.arctan2(b[..., 1] - a[..., 1], b[..., 0] - a[..., 0])

    def project(self, xy: np.ndarray) -> np.ndarray:
        return shapely.line_locate_point(self.line, shapely.points(xy))


def _map_arc(base: _Path, path: _Path, s: float) -> float:
    """Arc length on ``path`` (built vertex by vertex from ``base``) of the point at arc length ``s`` on ``base``."""
    i = int(np.clip(np.searchsorted(base.s, s, side="right") - 1, 0, len(base.s) - 2))
    u = (s - base.s[i]) / max(base.s[i + 1] - base.s[i], 1e-12)
    return float(path.s[i] + u * (path.s[i + 1] - path.s[i]))


def _obstacles(scene: Scene, path: _Path, base: _Path | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per step, for the path: obstacle arc positions of the rear extent (T, K), speeds (T, K), validity (T, K).

    Also returns the arc position of the agent centres for the ahead test.
    """
    rows_s, rows_v, rows_ok, rows_c = [], [], [], []
    if scene.agents:
        st = np.stack([np.asarray(a.states, dtype=np.float64) for a in scene.agents])  # (A, T, 4)
        length = np.array([a.length for a in scene.agents])[:, None]
        width = np.array([a.width for a in scene.agents])[:, None]
        valid = np.stack([np.asarray(a.valid, dtype=bool) for a in scene.agents])
        s_c = path.project(st[..., :2].reshape(-1, 2)).reshape(st.shape[:2])
        foot = path.xy(s_c)
        lat = np.hypot(st[..., 0] - foot[..., 0], st[..., 1] - foot[..., 1])
        rel = wrap_angle(st[..., 2] - path.heading(s_c))
        half_lat = 0.5 * (length * np.abs(np.sin(rel)) + width * np.abs(np.cos(rel)))
        half_lon = 0.5 * (length * np.abs(np.cos(rel)) + width * np.abs(np.sin(rel)))
        rows_s.extend(s_c - half_lon)
        rows_c.extend(s_c)
        rows_v.extend(np.maximum(st[..., 3] * np.cos(rel), 0.0))
        rows_ok.extend(valid & (lat - half_lat <= EGO_HALF_WIDTH))
    lanes = scene.lane_by_id
    route = set(scene.route_lane_ids)
    for light in scene.traffic_lights:
        lane = lanes.get(light.lane_id)
        if lane is None or light.lane_id not in route or not lane.is_connector:
            continue
        start = np.asarray(lane.centerline)[:1]
        s_stop = float(path.project(start)[0]) if base is None else _map_arc(base, path, float(base.project(start)[0]))
        rows_s.append(np.full(N_STATES, s_stop))
        rows_c.append(np.full(N_STATES, s_stop))
        rows_v.append(np.zeros(N_STATES))
        rows_ok.append(np.asarray(light.states) == LIGHT_RED)
    if not rows_s:
        empty = np.zeros((N_STATES, 0))
        return empty, empty, empty.astype(bool), empty
    return np.stack(rows_s, 1), np.stack(rows_v, 1), np.stack(rows_ok, 1), np.stack(rows_c, 1)


def _idm(
    s0: float, v0: float, targets: np.ndarray, obs_s: np.ndarray, obs_v: np.ndarray, obs_ok: np.ndarray, obs_c: np.ndarray
) -> np.ndarray:
    """IDM arc positions (P, T) for P target speeds."""
    p = len(targets)
    s = np.full(p, s0)
    v = np.full(p, max(v0, 0.0))
    out = np.zeros((p, N_STATES))
    sqrt_ab = 2.0 * np.sqrt(IDM_MAX_ACCEL * IDM_DECEL)
    for t in range(N_STATES):
        out[:, t] = s
        if t == N_STATES - 1:
            break
        front = s + EGO_FRONT
        ahead = obs_ok[t][None, :] & (obs_c[t][None, :] > front[:, None])  # (P, K)
        gap_all = np.where(ahead, obs_s[t][None, :] - front[:, None], np.inf)
        k = np.argmin(gap_all, axis=1) if gap_all.shape[1] else np.zeros(p, dtype=np.int64)
        gap = gap_all[np.arange(p), k] if gap_all.shape[1] else np.full(p, np.inf)
        lead_v = obs_v[t][k] if gap_all.shape[1] else np.zeros(p)
        free = 1.0 - (v / np.maximum(targets, 1e-3)) ** IDM_EXPONENT
        s_star = IDM_MIN_GAP + np.maximum(0.0, v * IDM_HEADWAY + v * (v - lead_v) / sqrt_ab)
        inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
        acc = IDM_MAX_ACCEL * (free - inter)
        s = s + v * DT
        v = np.maximum(v + acc * DT, 0.0)
    return out


def reference_proposals(scene: Scene) -> np.ndarray:
    """The 15 proposal references (15, 41, 3): world-frame rear-axle poses at 10 Hz.

    Order: for each lateral offset (0, +1, -1 m), the five speed fractions (0.2 ... 1.0).
    """
    base = _dedupe(np.asarray(scene.route_centerline, dtype=np.float64))
    if len(base) < 2:
        base = np.stack([scene.ego.pose[:2], scene.ego.pose[:2] + 1e-3 * np.array([1.0, 0.0])])
    limit = route_speed_limit(scene)
    targets = np.asarray(SPEED_FRACTIONS) * limit
    out = []
    base_path = _Path(_extend(base))
    for offset in LATERAL_OFFSETS:
        pts = base if offset == 0.0 else _offset_polyline(base, np.full(len(base), offset))
        path = _Path(_extend(pts))
        s0 = float(path.project(np.asarray(scene.ego.pose[:2])[None])[0])
        obs = _obstacles(scene, path, base_path)
        s = _idm(s0, float(scene.ego.speed), targets, *obs)
        xy = path.xy(s)
        out.append(np.concatenate([xy, path.heading(s)[..., None]], axis=-1))
    return np.concatenate(out, axis=0)
