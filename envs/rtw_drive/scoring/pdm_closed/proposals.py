"""PDM-Closed's 15 proposals (docs/scoring.md section 4).

Three paths -- the route centreline, its offset 1 m to the right and 1 m to the left -- each driven by IDM
(:mod:`.idm`) at 0.2, 0.4, 0.6, 0.8 and 1.0 times the speed limit of the starting lane (15 m/s where it has
none), in this order: proposal ``5 * path + speed``. Each proposal is 41 rear-axle poses at 10 Hz, the
path's poses at the arc lengths IDM reaches, starting from the projection of the ego's rear axle onto the
path with the ego's speed.

Paths. The vertices of the route centreline carry the heading of the segment that leaves them (the last
vertex that of the segment that reaches it); an offset path moves every vertex along the normal of that
heading. A path's pose at arc length s interpolates x, y and the unwrapped vertex headings linearly, with s
clipped to [1e-5 m, path length].

Leader, updated at the even states t = 2, 4, ..., 40 and kept at the odd ones (it was chosen for the path
at state t from the proposals' poses at t - 1 and the forecast at t, :mod:`.forecast`):

- candidates: the forecast objects and red connectors, except the collided ones, whose shape intersects the
  path's *corridor*: the path's vertices from the ego's projection on for the distance the fastest
  proposal covers in 5 s, as a polyline buffered by half the ego width (square caps);
- a candidate is ahead when the projection of its centroid onto the path lies beyond the proposal's arc
  length; the leader is the ahead candidate nearest to the ego footprint (first in forecast order on a
  tie), at arc length ego progress + that distance; its speed is |v| cos(its heading - ego heading) for a
  road user, 0 for a static object, and a red connector sets no speed;
- with no candidate ahead, the end of the path, less half the ego length, stands as an obstacle;
- NAVSIM fills one leader record per path and update, proposal after proposal, and a field that a
  proposal does not set keeps the previous proposal's value: after a moving leader, a proposal that sees
  nothing ahead (or a red connector) brakes for a path end moving at that leader's speed, and after a
  free road a proposal's leader keeps the half ego length as its rear length. This is reproduced;
- at the first state no leader has been chosen yet: the record is all zero, which IDM reads as a standing
  obstacle at the minimum gap (1 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import shapely.ops

from rtw_drive.scenes.scene import N_STATES, Lane, Scene
from rtw_drive.scenes.vehicle import EGO_LENGTH, EGO_WIDTH
from rtw_drive.scoring.arc_length import first_nearest_arc
from rtw_drive.scoring.geometry import ego_box_centers, ego_corners, lane_polygon, wrap_angle
from rtw_drive.scoring.route_lanes import DEFAULT_ROUTE_LANES, on_route_lane_ids

from .forecast import Forecast, build_forecast
from .idm import idm_step

SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
#: Lateral offsets of the three paths (m, left positive): centreline, right, left.
LATERAL_OFFSETS = (0.0, -1.0, 1.0)
N_PROPOSALS = len(SPEED_FRACTIONS) * len(LATERAL_OFFSETS)
DEFAULT_SPEED_LIMIT = 15.0
#: Corridor length: the distance the fastest proposal covers in this time (s).
CORRIDOR_HORIZON = 5.0
#: States between leader updates.
LEADER_UPDATE = 2
#: Smallest arc length a path pose is taken at (m).
MIN_ARC = 1e-5


@dataclass(frozen=True)
class Proposals:
    """PDM-Closed's proposals for one scene."""

    poses: np.ndarray  #: (15, 41, 3) world-frame rear-axle poses at 10 Hz
    speed_limit: float  #: the starting lane's speed limit (or the default), m/s
    starting_lane: int | None  #: id of the starting lane (None without on-route lanes)


class Path:
    """A polyline with per-vertex headings, looked up by arc length."""

    def __init__(self, xy: np.ndarray, heading: np.ndarray) -> None:
        self.xy = np.asarray(xy, dtype=np.float64)
        self.heading = np.unwrap(np.asarray(heading, dtype=np.float64))
        self.arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(self.xy, axis=0).T))])
        self.length = float(self.arc[-1])
        self.line = shapely.LineString(self.xy)
        shapely.prepare(self.line)
        self.simple = bool(shapely.is_simple(self.line))  # else projections may tie (rtw_drive.scoring.arc_length)

    def poses(self, arc: np.ndarray) -> np.ndarray:
        """(..., 3) poses at arc lengths ``arc`` (clipped to the path)."""
        s = np.clip(np.asarray(arc, dtype=np.float64), MIN_ARC, self.length)
        x = np.interp(s, self.arc, self.xy[:, 0])
        y = np.interp(s, self.arc, self.xy[:, 1])
        return np.stack([x, y, wrap_angle(np.interp(s, self.arc, self.heading))], axis=-1)

    def project(self, xy: np.ndarray) -> np.ndarray:
        """Arc lengths of the nearest points of the path to (K, 2) points (ties toward the path's start)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self.simple:
            return shapely.line_locate_point(self.line, shapely.points(xy))
        return first_nearest_arc(self.xy, xy)

    def corridor(self, start: float, length: float, width: float) -> shapely.Geometry:
        """The vertices with arc length in [start, start + length] as a polyline, buffered by width / 2."""
        a = float(np.clip(start, 0.0, self.length))
        b = float(np.clip(start + length, 0.0, self.length))
        keep = (a <= self.arc) & (self.arc <= b)
        line = shapely.LineString(self.xy[keep]) if keep.sum() > 1 else shapely.ops.substring(self.line, a, b)
        poly = line.buffer(width / 2.0, cap_style="square")
        shapely.prepare(poly)
        return poly


def _vertex_headings(xy: np.ndarray) -> np.ndarray:
    d = np.diff(xy, axis=0)
    seg = np.arctan2(d[:, 1], d[:, 0])
    return np.append(seg, seg[-1])


def proposal_paths(scene: Scene) -> list[Path]:
    """The centreline and its two offsets (order of :data:`LATERAL_OFFSETS`)."""
    xy = np.asarray(scene.route_centerline, dtype=np.float64)
    xy = xy[np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 0.0])]
    if len(xy) < 2:  # a degenerate route: a 1 mm stub along the ego heading
        h = float(scene.ego.pose[2])
        xy = np.stack([xy[0], xy[0] + 1e-3 * np.array([np.cos(h), np.sin(h)])])
    heading = _vertex_headings(xy)
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=-1)
    return [Path(xy + offset * normal, heading) for offset in LATERAL_OFFSETS]


def starting_lane(scene: Scene, route_lanes: str = DEFAULT_ROUTE_LANES) -> Lane | None:
    """PDM-Closed's starting lane: among the on-route lanes (of ``route_lanes``, in the order of
    :func:`rtw_drive.scoring.route_lanes.on_route_lane_ids`) whose polygon holds the rear axle, the one with the
    smallest heading error (at its centreline vertex nearest the rear axle); else the first on-route lane
    whose polygon holds the ego box centre; else the on-route lane nearest the ego footprint."""
    lanes = scene.lane_by_id
    route = [lanes[i] for i in on_route_lane_ids(scene, route_lanes)]
    if not route:
        return None
    pose = np.asarray(scene.ego.pose, dtype=np.float64)
    polys = [lane_polygon(lane) for lane in route]
    rear = shapely.Point(pose[0], pose[1])
    best, best_error = None, np.inf
    for lane, poly in zip(route, polys, strict=True):
        if not shapely.intersects(poly, rear):
            continue
        c = np.asarray(lane.centerline, dtype=np.float64)
        i = int(np.argmin(np.hypot(c[:, 0] - pose[0], c[:, 1] - pose[1])))
        error = abs(float(wrap_angle(_vertex_headings(c)[i] - pose[2])))
        if error < best_error:
            best, best_error = lane, error
    if best is not None:
        return best
    center = shapely.Point(*ego_box_centers(pose[None])[0])
    footprint = shapely.Polygon(ego_corners(pose[None])[0])
    nearest, nearest_distance = route[0], np.inf
    for lane, poly in zip(route, polys, strict=True):
        if shapely.contains(poly, center):
            return lane
        d = float(shapely.distance(poly, footprint))
        if d < nearest_distance:
            nearest, nearest_distance = lane, d
    return nearest


def generate_proposals(scene: Scene, forecast: Forecast | None = None, route_lanes: str = DEFAULT_ROUTE_LANES) -> Proposals:
    """PDM-Closed's 15 proposals for ``scene`` (see the module docstring); ``route_lanes`` chooses the on-route
    lanes of the starting lane and of the forecast's red connectors (when ``forecast`` is not given)."""
    forecast = build_forecast(scene, route_lanes) if forecast is None else forecast
    lane = starting_lane(scene, route_lanes)
    limit = DEFAULT_SPEED_LIMIT if lane is None or lane.speed_limit is None else float(lane.speed_limit)
    targets = np.asarray(SPEED_FRACTIONS) * limit
    poses = _drive(proposal_paths(scene), np.asarray(scene.ego.pose, dtype=np.float64), float(scene.ego.speed), targets,
                   forecast)  # fmt: skip
    return Proposals(poses, limit, None if lane is None else int(lane.id))


class _PathSet:
    """The three paths as one lookup table (each path's arc lengths shifted past the previous path's end)."""

    def __init__(self, paths: list[Path], per_path: int) -> None:
        self.paths = paths
        lengths = np.array([p.length for p in paths])
        self.offset = np.concatenate([[0.0], np.cumsum(lengths + 1.0)[:-1]])
        self.arc = np.concatenate([p.arc + o for p, o in zip(paths, self.offset, strict=True)])
        self.x = np.concatenate([p.xy[:, 0] for p in paths])
        self.y = np.concatenate([p.xy[:, 1] for p in paths])
        self.heading = np.concatenate([p.heading for p in paths])
        self.per_path = per_path
        self.length = np.repeat(lengths, per_path)
        self.shift = np.repeat(self.offset, per_path)

    def poses(self, arc: np.ndarray) -> np.ndarray:
        s = np.clip(arc, MIN_ARC, self.length) + self.shift
        return np.stack([np.interp(s, self.arc, self.x), np.interp(s, self.arc, self.y),
                         wrap_angle(np.interp(s, self.arc, self.heading))], axis=-1)  # fmt: skip


def _drive(paths: list[Path], pose: np.ndarray, speed0: float, targets: np.ndarray, forecast: Forecast) -> np.ndarray:
    """(15, 41, 3) poses: every path driven at every target speed."""
    per_path = len(targets)
    table = _PathSet(paths, per_path)
    fc = forecast
    n_red = len(fc.red_polygons)
    objects = {
        "is_red": np.arange(fc.n_objects + n_red) >= fc.n_objects,
        "is_agent": np.concatenate([fc.is_agent, np.zeros(n_red, dtype=bool)]),
        "speed": np.concatenate([fc.speed, np.zeros(n_red)]),
        "heading": np.concatenate([fc.heading, np.zeros(n_red)]),
    }
    red_centroids = shapely.get_coordinates(shapely.centroid(fc.red_polygons)).reshape(-1, 2)
    start = np.array([float(p.project(pose[None, :2])[0]) for p in paths])
    corridor_length = float(np.max(np.abs(targets))) * CORRIDOR_HORIZON
    corridors = np.array([p.corridor(a, corridor_length, EGO_WIDTH) for p, a in zip(paths, start, strict=True)])
    # objects far from every corridor are never candidates: their polygons are not built
    lo = np.min([c.bounds[:2] for c in corridors], axis=0)
    hi = np.max([c.bounds[2:] for c in corridors], axis=0)
    reach = np.hypot(fc.half_length, fc.half_width)[:, None]
    arc = np.repeat(start, per_path)
    speed = np.full(len(arc), speed0)
    target = np.tile(targets, len(paths))
    out = np.zeros((N_STATES, len(arc), 3))
    out[0] = table.poses(arc)
    lead = np.zeros((len(arc), 3))  # leader progress, speed, rear length
    for t in range(1, N_STATES):
        if t % LEADER_UPDATE == 0:
            centers = fc.centers(t)
            near = np.flatnonzero(np.all((centers >= lo - reach) & (centers <= hi + reach), axis=1) & ~fc.collided)
            idx = np.concatenate([near, fc.n_objects + np.flatnonzero(~fc.red_collided)])
            polys = np.concatenate([fc.object_polygons(t, near), fc.red_polygons[~fc.red_collided]])
            centroids = np.concatenate([centers, red_centroids])[idx]
            lead = _leaders(table, corridors, polys, centroids, idx, objects, arc, out[t - 1])
        arc, speed = idm_step(arc, speed, target, lead[:, 0], lead[:, 1], lead[:, 2])
        out[t] = table.poses(arc)
    return np.moveaxis(out, 0, 1)


def _leaders(table: _PathSet, corridors: np.ndarray, polys: np.ndarray, centroids: np.ndarray, index: np.ndarray,
             objects: dict[str, np.ndarray], arc: np.ndarray, ego_poses: np.ndarray) -> np.ndarray:  # fmt: skip
    """Leader records (15, 3) at one update (see the module docstring); ``polys`` and ``centroids`` are those of the
    forecast entries ``index`` (objects near the corridors and red connectors, none collided)."""
    out = np.zeros((len(arc), 3))
    per_path = table.per_path
    if len(polys):
        in_corridor = shapely.intersects(corridors[:, None], polys[None, :])  # (paths, K)
    else:
        in_corridor = np.zeros((len(corridors), 0), dtype=bool)
    ego = shapely.polygons(ego_corners(ego_poses)) if in_corridor.any() else None
    for j, path in enumerate(table.paths):
        cand = np.flatnonzero(in_corridor[j])
        rows = slice(j * per_path, (j + 1) * per_path)
        if not len(cand):  # free road for every proposal of the path (no leader speed was set at this update)
            out[rows] = (path.length, 0.0, EGO_LENGTH / 2.0)
            continue
        cand_arc = path.project(centroids[cand])
        dist = shapely.distance(ego[rows, None], polys[cand][None, :])  # (P, C)
        dist_ahead = np.where(cand_arc[None, :] > arc[rows, None], dist, np.inf)
        m = np.argmin(dist_ahead, axis=1)
        gap = dist_ahead[np.arange(per_path), m]
        led = np.isfinite(gap)
        k = index[cand[m]]
        heading_error = wrap_angle(objects["heading"][k] - ego_poses[rows, 2])
        speed = np.where(objects["is_agent"][k], objects["speed"][k] * np.cos(heading_error), 0.0)
        out[rows, 0] = np.where(led, arc[rows] + np.where(led, gap, 0.0), path.length)
        # the fields a proposal leaves unset keep the previous proposal's values (module docstring)
        out[rows, 1] = _carry(speed, led & ~objects["is_red"][k])
        out[rows, 2] = _carry(np.full(per_path, EGO_LENGTH / 2.0), ~led)
    return out


def _carry(values: np.ndarray, is_set: np.ndarray) -> np.ndarray:
    """Each entry's own value where it is set, else the last set value before it (0 before any)."""
    last = np.maximum.accumulate(np.where(is_set, np.arange(len(values)), -1))
    return np.where(last >= 0, values[np.maximum(last, 0)], 0.0)
