"""A NAVSIM metric cache (as read by :mod:`~rtw_drive.scenes.navsim.unpickler`) -> :class:`~rtw_drive.Scene`.

What is read from which field is listed in docs/navsim.md. In short: the ego at t = 0 from ``ego_state``; the
other road users per 0.1 s step from the observation (v2: its detection tracks, i.e. the tracked objects; v1.1:
its occupancy maps, with each object's type and velocity from ``unique_objects``); the drivable areas and the
lane / lane-connector polygons from ``drivable_area_map``; ``route_lane_ids``; the route centreline from
``centerline``; red on-route lane connectors per step; the human trajectory (v2) and the past ego trajectory (v2);
PDM-Closed's trajectory as EP's reference (:attr:`Scene.ep_reference`).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import shapely

from rtw_drive.scenes.navsim.unpickler import Enum, Record, class_name
from rtw_drive.scenes.scene import (
    DT,
    LIGHT_RED,
    LIGHT_UNKNOWN,
    N_PAST,
    N_STATES,
    PLAN_DT,
    Agent,
    DrivableArea,
    EgoState,
    Lane,
    Scene,
    TrafficLight,
    _wrap,
)
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH

#: The versions this reader knows, and the MetricCache fields each has.
VERSIONS = ("v1_1", "v2")
V1_1_FIELDS = ("file_path", "trajectory", "ego_state", "observation", "centerline", "route_lane_ids", "drivable_area_map")
V2_FIELDS = (
    "file_path", "log_name", "timepoint", "scene_type", "trajectory", "human_trajectory", "past_human_trajectory",
    "ego_state", "observation", "centerline", "route_lane_ids", "drivable_area_map", "past_detections_tracks",
    "current_tracked_objects", "future_tracked_objects", "map_parameters",
)  # fmt: skip

#: nuPlan TrackedObjectType value -> (Agent.kind, Agent.subtype)
OBJECT_TYPES: dict[int, tuple[str, str | None]] = {
    0: ("vehicle", None),
    1: ("pedestrian", None),
    2: ("cyclist", None),
    3: ("static", "cone"),
    4: ("static", "barrier"),
    5: ("static", "sign"),
    6: ("static", "generic"),
}
_EGO_TYPE = 7
#: nuPlan SemanticMapLayer values the drivable-area map uses
LANE, INTERSECTION, DRIVABLE_AREA, LANE_CONNECTOR, CARPARK_AREA, ROADBLOCK = 0, 1, 5, 11, 15, 17
_AREA_KINDS = {ROADBLOCK: "road", DRIVABLE_AREA: "road", INTERSECTION: "intersection", CARPARK_AREA: "car_park"}
_RED_LIGHT_PREFIX = "red_light_"


class CacheFormatError(ValueError):
    """The metric cache lacks a field or holds something unexpected (the message says what, where)."""


# ---------------------------------------------------------------------------------------------------- field access
def field(obj: Any, name: str, where: str) -> Any:
    """``obj.name`` of a stand-in, or :class:`CacheFormatError` naming ``where.name``."""
    d = getattr(obj, "__dict__", None)
    if not isinstance(obj, Record) or d is None or name not in d:
        got = class_name(obj) or type(obj).__name__
        raise CacheFormatError(f"missing field {where}.{name} (in a {got})")
    return d[name]


def arg(obj: Any, i: int, where: str) -> Any:
    """The ``i``-th constructor input of a stand-in pickled by ``__reduce__`` (``PDMPath``, ``PDMOccupancyMap``...)."""
    args = obj.__dict__.get("args", ()) if isinstance(obj, Record) else ()
    if len(args) <= i:
        raise CacheFormatError(f"missing field {where} (constructor input {i} of a {class_name(obj) or type(obj).__name__})")
    return args[i]


def _num(value: Any, where: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise CacheFormatError(f"{where}: expected a number, got {type(value).__name__}") from exc
    if not np.isfinite(out):
        raise CacheFormatError(f"{where}: not finite ({out})")
    return out


def _se2(state: Any, where: str) -> np.ndarray:
    return np.array([_num(field(state, k, where), f"{where}.{k}") for k in ("x", "y", "heading")])


def _vec2(state: Any, where: str) -> np.ndarray:
    return np.array([_num(field(state, k, where), f"{where}.{k}") for k in ("_x", "_y")])


def _enum_value(obj: Any, where: str) -> int:
    if not isinstance(obj, Enum):
        raise CacheFormatError(f"{where}: expected an enum, got {class_name(obj) or type(obj).__name__}")
    return int(obj.value)


def _time_us(time_point: Any, where: str) -> int:
    return int(field(time_point, "time_us", where))


def detect_version(cache: Any) -> str:
    """ "v1_1" or "v2" from the MetricCache's fields (v1.1 has 7, v2 the 16 of :data:`V2_FIELDS`)."""
    if class_name(cache) != "navsim.planning.metric_caching.metric_cache.MetricCache":
        raise CacheFormatError(f"not a NAVSIM MetricCache (the pickle holds a {class_name(cache) or type(cache).__name__})")
    names = set(cache.__dict__) - {"args"}
    if names == set(V1_1_FIELDS):
        return "v1_1"
    if set(V2_FIELDS) <= names:
        return "v2"
    missing = sorted(set(V2_FIELDS) - names) if len(names) > len(V1_1_FIELDS) else sorted(set(V1_1_FIELDS) - names)
    raise CacheFormatError(
        f"unknown MetricCache version: {len(names)} fields {sorted(names)} match neither v1.1 ({len(V1_1_FIELDS)} "
        f"fields) nor v2 ({len(V2_FIELDS)} fields); missing {missing}"
    )


# ---------------------------------------------------------------------------------------------------- ego states
def _ego(state: Any, where: str) -> dict[str, Any]:
    fp = field(state, "_car_footprint", where)
    dyn = field(state, "_dynamic_car_state", where)
    vp = field(fp, "_vehicle_parameters", f"{where}._car_footprint")
    vel = _vec2(field(dyn, "_rear_axle_velocity_2d", f"{where}._dynamic_car_state"), f"{where}.velocity")
    acc = _vec2(field(dyn, "_rear_axle_acceleration_2d", f"{where}._dynamic_car_state"), f"{where}.acceleration")
    return {
        "pose": _se2(field(fp, "rear_axle", f"{where}._car_footprint"), f"{where}.rear_axle"),
        "velocity": vel,
        "acceleration": acc,
        "yaw_rate": _num(field(dyn, "_angular_velocity", f"{where}._dynamic_car_state"), f"{where}.angular_velocity"),
        "steering": _num(field(state, "_tire_steering_angle", where), f"{where}.tire_steering_angle"),
        "time_us": _time_us(field(state, "_time_point", where), f"{where}._time_point"),
        "vehicle": [float(a) for a in vp.args[:5]] if isinstance(vp, Record) and len(vp.args) >= 5 else None,
    }


def _trajectory_states(traj: Any, where: str) -> list[dict[str, Any]]:
    states = arg(traj, 0, f"{where} (its states)")
    if not isinstance(states, (list, tuple)) or len(states) < 2:
        raise CacheFormatError(f"{where}: expected a list of at least 2 ego states")
    return [_ego(s, f"{where}[{i}]") for i, s in enumerate(states)]


def _interp_poses(times_us: np.ndarray, poses: np.ndarray, at_us: np.ndarray) -> np.ndarray:
    """Rear-axle poses at ``at_us`` (clipped to the trajectory's span): x, y linear, heading unwrapped, linear
    and wrapped (nuPlan's InterpolatedTrajectory)."""
    at = np.clip(at_us.astype(np.float64), times_us[0], times_us[-1])
    t = times_us.astype(np.float64)
    heading = np.unwrap(poses[:, 2])
    return np.stack([np.interp(at, t, poses[:, 0]), np.interp(at, t, poses[:, 1]), _wrap(np.interp(at, t, heading))], axis=-1)


def navsim_sample_times(start_us: int, horizon: float = (N_STATES - 1) * DT, interval: float = DT) -> np.ndarray:
    """The time stamps (us) NAVSIM samples a trajectory at for scoring: t0 + k * interval in float seconds,
    truncated to whole microseconds (as ``get_trajectory_as_array`` computes them)."""
    times_s = np.arange(0.0, horizon + interval, interval) + start_us * 1e-6
    return np.array([int(t * 1e6) for t in times_s], dtype=np.int64)


def ep_reference(traj: Any, start_us: int) -> np.ndarray:
    """(41, 3) world-frame rear-axle poses of PDM-Closed's stored trajectory at the scorer's 41 time stamps."""
    states = _trajectory_states(traj, "trajectory")
    times = np.array([s["time_us"] for s in states], dtype=np.int64)
    poses = np.stack([s["pose"] for s in states])
    if np.any(np.diff(times) <= 0):
        raise CacheFormatError("trajectory: time stamps are not increasing")
    return _interp_poses(times, poses, navsim_sample_times(start_us))[:N_STATES]


# ---------------------------------------------------------------------------------------------------- objects
def _box_from_polygon(poly: Any) -> tuple[np.ndarray, float, float]:
    """Centre (x, y, heading), length and width of an oriented box polygon (nuPlan corner order FL, RL, RR, FR)."""
    c = np.asarray(shapely.get_coordinates(poly), dtype=np.float64)[:4]
    if len(c) < 4:
        raise CacheFormatError("observation: an object polygon has fewer than 4 corners")
    fl, rl, rr = c[0], c[1], c[2]
    center = c.mean(axis=0)
    d = fl - rl
    return np.array([center[0], center[1], np.arctan2(d[1], d[0])]), float(np.hypot(*d)), float(np.hypot(*(rl - rr)))


def _object(obj: Any, where: str) -> dict[str, Any]:
    meta = field(obj, "_metadata", where)
    box = field(obj, "_box", where)
    kind_value = _enum_value(field(obj, "_tracked_object_type", where), f"{where}._tracked_object_type")
    vel = obj.__dict__.get("_velocity")
    return {
        "token": str(field(meta, "track_token", f"{where}._metadata")),
        "type": kind_value,
        "pose": _se2(field(box, "_center", f"{where}._box"), f"{where}._box._center"),
        "length": _num(field(box, "_length", f"{where}._box"), f"{where}._box._length"),
        "width": _num(field(box, "_width", f"{where}._box"), f"{where}._box._width"),
        "speed": 0.0 if vel is None else float(np.hypot(*_vec2(vel, f"{where}._velocity"))),
    }


def _frames_from_tracks(tracks: list, where: str) -> list[list[dict[str, Any]]]:
    frames = []
    for t, det in enumerate(tracks):
        objs = field(field(det, "tracked_objects", f"{where}[{t}]"), "tracked_objects", f"{where}[{t}].tracked_objects")
        frames.append([_object(o, f"{where}[{t}].object[{i}]") for i, o in enumerate(objs)])
    return frames


def _frames_from_occupancy(obs: Any) -> tuple[list[list[dict[str, Any]]], list[set[str]]]:
    """v1.1: the objects per frame from the occupancy maps (box from its polygon), type / size / first speed from
    ``unique_objects``; red-light tokens per frame."""
    maps = field(obs, "_occupancy_maps", "observation")
    unique = field(obs, "_unique_objects", "observation")
    if not isinstance(unique, dict):
        raise CacheFormatError("observation._unique_objects: expected a mapping of tokens to objects")
    info = {str(k): _object(v, f"observation._unique_objects[{k!r}]") for k, v in unique.items()}
    frames, reds = [], []
    for t, occ in enumerate(maps):
        tokens = arg(occ, 0, f"observation._occupancy_maps[{t}] tokens")
        geoms = arg(occ, 1, f"observation._occupancy_maps[{t}] geometries")
        frame, red = [], set()
        for token, geom in zip(tokens, geoms, strict=False):
            token = str(token)
            if token.startswith(_RED_LIGHT_PREFIX):
                red.add(token[len(_RED_LIGHT_PREFIX) :])
                continue
            if token not in info:
                raise CacheFormatError(f"observation._occupancy_maps[{t}]: object {token!r} is not in unique_objects")
            pose, _, _ = _box_from_polygon(geom)
            frame.append({**info[token], "pose": pose, "speed": None})
        frames.append(frame)
        reds.append(red)
    for token, first in info.items():  # NAVSIM reads an object's speed from its first occurrence
        for frame in frames:
            hit = next((o for o in frame if o["token"] == token), None)
            if hit is not None:
                hit["speed"] = first["speed"]
                break
    return frames, reds


def _int_ids(tokens: list[str]) -> tuple[dict[str, int], bool]:
    """Integer ids for string tokens: the numbers themselves where all are distinct decimal integers, else 0, 1, ..."""
    try:
        ids = {t: int(t) for t in tokens}
        if len(set(ids.values())) == len(tokens) and all(str(v) == t for t, v in ids.items()):
            return ids, True
    except ValueError:
        pass
    return {t: i for i, t in enumerate(tokens)}, False


def _agents(frames: list[list[dict[str, Any]]], ego_pose: np.ndarray) -> tuple[list[Agent], dict[str, Any]]:
    """Agents with (41, 4) states and validity from per-frame objects; frames past 4 s are dropped (counted)."""
    tokens = list(dict.fromkeys(o["token"] for frame in frames for o in frame if o["type"] != _EGO_TYPE))
    ids, numeric = _int_ids(tokens)
    n = N_STATES
    states = {t: np.zeros((n, 4)) for t in tokens}
    valid = {t: np.zeros(n, dtype=bool) for t in tokens}
    first: dict[str, dict[str, Any]] = {}
    speed_given = {t: np.full(n, np.nan) for t in tokens}
    for k, frame in enumerate(frames[:n]):
        for o in frame:
            t = o["token"]
            if o["type"] == _EGO_TYPE:
                continue
            first.setdefault(t, o)
            states[t][k, :3] = o["pose"]
            valid[t][k] = True
            if o["speed"] is not None:
                speed_given[t][k] = o["speed"]
    beyond = sorted({o["token"] for frame in frames[n:] for o in frame} - {t for t in tokens if valid[t].any()})
    agents = []
    for t in tokens:
        if not valid[t].any():
            continue
        kind, subtype = OBJECT_TYPES.get(first[t]["type"], ("static", "generic"))
        st, v = states[t], valid[t]
        idx = np.flatnonzero(v)
        # fill absent steps with the nearest present pose (never read: the scorer masks them with ``valid``)
        fill = idx[np.clip(np.searchsorted(idx, np.arange(n)), 0, len(idx) - 1)]
        st[~v, :3] = st[fill[~v], :3]
        speed = np.zeros(n)
        if kind != "static" and len(idx) > 1:
            step = np.hypot(*np.diff(st[:, :2], axis=0).T) / DT
            speed[1:] = step
            speed[0] = step[0]
        given = speed_given[t]
        speed = np.where(np.isfinite(given), given, speed)
        st[:, 3] = np.where(v, speed, 0.0)
        size = {"length": first[t]["length"], "width": first[t]["width"]}
        agents.append(Agent(id=ids[t], kind=kind, **size, states=st, valid=v.copy(), subtype=subtype))
    notes: dict[str, Any] = {
        "objects_only_after_4s": len(beyond),
        "frames_after_4s_with_objects": sum(1 for frame in frames[n:] if frame),
    }
    if not numeric:
        notes["agent_tokens"] = {str(ids[t]): t for t in tokens}
    return agents, notes


# ---------------------------------------------------------------------------------------------------- map
def _polygons(geom: Any) -> list:
    if geom is None or shapely.is_empty(geom):
        return []
    kind = shapely.get_type_id(geom)
    if kind == 3:  # Polygon
        return [geom]
    if kind in (6, 7):  # MultiPolygon, GeometryCollection
        return [g for g in shapely.get_parts(geom) if shapely.get_type_id(g) == 3 and not shapely.is_empty(g)]
    return []


def _resample(line: np.ndarray, n: int) -> np.ndarray:
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0.0:
        return np.repeat(line[:1], n, axis=0)
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, line[:, 0]), np.interp(u, s, line[:, 1])], axis=-1)


def lane_from_polygon(lane_id: int, poly: Any, is_connector: bool) -> Lane:
    """A :class:`Lane` whose boundaries reproduce ``poly`` exactly (``lane_polygon`` joins the left boundary and
    the reversed right one): the clockwise ring split in two halves. The centreline and widths are approximated
    from the halves (the cache stores none; the scorer does not read them for imported scenes)."""
    ring = np.asarray(shapely.get_coordinates(shapely.geometry.polygon.orient(poly, sign=-1.0).exterior), dtype=np.float64)
    ring = ring[:-1]
    h = max(1, len(ring) // 2)
    left, right = ring[:h], ring[h:][::-1]
    m = max(len(left), len(right), 2)
    lres, rres = _resample(left, m), _resample(right, m)
    center = 0.5 * (lres + rres)
    keep = np.concatenate([[True], np.hypot(*np.diff(center, axis=0).T) > 1e-6])
    if keep.sum() < 2:
        keep[:] = True
    width = np.maximum(np.hypot(*(lres - rres).T), 0.1)[keep]
    return Lane(id=lane_id, centerline=center[keep], width=width, is_connector=is_connector, left_boundary=left.copy(),
                right_boundary=right.copy())  # fmt: skip


def _command(route: np.ndarray, pose: np.ndarray, lookahead: float = 40.0) -> str:
    """left / straight / right from the route's heading change over ``lookahead`` metres past the ego."""
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route, axis=0).T))])
    k0 = int(np.argmin(np.hypot(*(route - pose[:2]).T)))
    k1 = int(min(np.searchsorted(s, s[k0] + lookahead), len(route) - 1))
    if k1 <= k0:
        return "straight"
    d = route[k1] - route[k1 - 1]
    change = float(_wrap(np.arctan2(d[1], d[0]) - pose[2]))
    return "left" if change > np.radians(30) else "right" if change < -np.radians(30) else "straight"


# ---------------------------------------------------------------------------------------------------- the scene
def _past(
    past: list[dict[str, Any]] | None, ego: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, str]:
    """(16, 3) rear-axle poses at -1.5 ... 0 s with their recorded speeds and accelerations (16,): the past ego
    trajectory interpolated linearly in time (v2; as NAVSIM interpolates it for HC), else the ego moved back at its
    speed along its heading and no recorded kinematics (v1.1 caches hold no past)."""
    t0 = ego["time_us"]
    at = t0 + np.round(np.arange(-(N_PAST - 1), 1) * DT * 1e6).astype(np.int64)
    if past:
        times = np.array([s["time_us"] for s in past], dtype=np.int64)
        poses = np.stack([s["pose"] for s in past])
        kin = np.array([[s["velocity"][0], s["acceleration"][0]] for s in past])
        if times[-1] < t0:  # the past ends before t = 0: add the ego itself
            times, poses = np.append(times, t0), np.vstack([poses, ego["pose"]])
            kin = np.vstack([kin, [ego["velocity"][0], ego["acceleration"][0]]])
        if np.all(np.diff(times) > 0):
            out = _interp_poses(times, poses, at)
            out[-1] = ego["pose"]
            clipped = np.clip(at, times[0], times[-1]).astype(np.float64)
            speeds = np.interp(clipped, times.astype(np.float64), kin[:, 0])
            accels = np.interp(clipped, times.astype(np.float64), kin[:, 1])
            speeds[-1], accels[-1] = ego["velocity"][0], ego["acceleration"][0]
            return out, speeds, accels, "past_human_trajectory"
    x, y, h = ego["pose"]
    back = (at - t0) * 1e-6 * ego["velocity"][0]
    poses = np.stack([x + back * np.cos(h), y + back * np.sin(h), np.full(N_PAST, h)], axis=-1)
    return poses, None, None, "constant_velocity"


def _human_states(poses_world: np.ndarray, ego: dict[str, Any]) -> np.ndarray:
    """(41, 4) states from the ego pose at t = 0 and 8 world-frame poses at 0.5 ... 4.0 s: linear at 10 Hz
    (heading along the shorter arc), speed from the displacements (the ego's own at t = 0)."""
    knots = np.vstack([ego["pose"], poses_world])
    tk = np.arange(len(knots)) * PLAN_DT
    t = np.arange(N_STATES) * DT
    heading = np.unwrap(knots[:, 2])
    xyh = np.stack([np.interp(t, tk, knots[:, 0]), np.interp(t, tk, knots[:, 1]), _wrap(np.interp(t, tk, heading))], -1)
    speed = np.empty(N_STATES)
    speed[0] = ego["velocity"][0]
    speed[1:] = np.hypot(*np.diff(xyh[:, :2], axis=0).T) / DT
    return np.column_stack([xyh, speed])


def _ego_to_world(pose: np.ndarray, local: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    x = pose[0] + c * local[:, 0] - s * local[:, 1]
    y = pose[1] + s * local[:, 0] + c * local[:, 1]
    return np.stack([x, y, _wrap(local[:, 2] + pose[2])], axis=-1)


def _read_map(cache: Any) -> tuple[list[Lane], list[DrivableArea], dict[str, int], bool, dict[str, int]]:
    """Lanes and drivable areas of ``drivable_area_map``, the lane ids by token, and the map types left out."""
    dam = field(cache, "drivable_area_map", "MetricCache")
    tokens = [str(t) for t in arg(dam, 0, "drivable_area_map tokens")]
    types = [_enum_value(m, f"drivable_area_map map type {i}") for i, m in enumerate(arg(dam, 1, "drivable_area_map types"))]
    geoms = list(arg(dam, 2, "drivable_area_map geometries"))
    if not len(tokens) == len(types) == len(geoms):
        raise CacheFormatError(f"drivable_area_map: {len(tokens)} tokens, {len(types)} types, {len(geoms)} geometries")
    lane_ids, numeric = _int_ids([t for t, k in zip(tokens, types, strict=True) if k in (LANE, LANE_CONNECTOR)])
    lanes, areas, skipped = [], [], {}
    for t, k, g in zip(tokens, types, geoms, strict=True):
        parts = _polygons(g)
        if k in (LANE, LANE_CONNECTOR):
            if parts:  # a lane in several pieces keeps its largest (lanes are single polygons in nuPlan's maps)
                lanes.append(lane_from_polygon(lane_ids[t], max(parts, key=lambda q: q.area), k == LANE_CONNECTOR))
        elif k in _AREA_KINDS:
            for q in parts:
                ext = np.asarray(shapely.get_coordinates(q.exterior))[:-1]
                holes = [np.asarray(shapely.get_coordinates(r))[:-1] for r in q.interiors]
                areas.append(DrivableArea(kind=_AREA_KINDS[k], exterior=ext, holes=holes))
        else:
            skipped[str(k)] = skipped.get(str(k), 0) + 1
    if not areas:
        raise CacheFormatError("drivable_area_map: no drivable polygon (roadblock, intersection, car park)")
    return lanes, areas, lane_ids, numeric, skipped


def _read_objects(cache: Any, version: str) -> tuple[list[list[dict[str, Any]]], list[set[str]]]:
    """The objects per 0.1 s frame and the red-light connector tokens per frame."""
    obs = field(cache, "observation", "MetricCache")
    if version != "v2":
        return _frames_from_occupancy(obs)
    tracks = obs.__dict__.get("_detections_tracks")
    if tracks is None:  # the cache's own lists (the observation holds the same objects)
        tracks = list(field(cache, "current_tracked_objects", "MetricCache"))
        tracks += list(field(cache, "future_tracked_objects", "MetricCache"))
    frames = _frames_from_tracks(list(tracks), "observation._detections_tracks")
    reds = []
    for entry in obs.__dict__.get("_occupancy_maps_tl") or []:
        names = entry[0] if isinstance(entry, (tuple, list)) and entry else []
        reds.append({str(n)[len(_RED_LIGHT_PREFIX) :] for n in names if str(n).startswith(_RED_LIGHT_PREFIX)})
    return frames, reds


def _lights(reds: list[set[str]], lane_ids: dict[str, int]) -> tuple[list[TrafficLight], int]:
    """One light per connector red at some step (red there, unknown elsewhere), and the count of red connectors
    missing from the map."""
    lights, unknown = [], 0
    for r in sorted({r for frame in reds[:N_STATES] for r in frame}):
        if r not in lane_ids:
            unknown += 1
            continue
        states = np.full(N_STATES, LIGHT_UNKNOWN, dtype=np.int64)
        for k, frame in enumerate(reds[:N_STATES]):
            if r in frame:
                states[k] = LIGHT_RED
        lights.append(TrafficLight(lane_id=lane_ids[r], states=states))
    return lights, unknown


def _human(cache: Any, version: str, pose: np.ndarray, ego: dict[str, Any], reference: np.ndarray) -> tuple[np.ndarray, str]:
    """(41, 4) human states: the v2 human trajectory, else PDM-Closed's trajectory standing in for it."""
    ht = field(cache, "human_trajectory", "MetricCache") if version == "v2" else None
    if ht is None:  # v1.1, or a synthetic v2 scene
        return _human_states(reference[5::5], ego), "pdm_closed"
    local = np.asarray(field(ht, "poses", "human_trajectory"), dtype=np.float64)
    if local.shape != (8, 3) or not np.all(np.isfinite(local)):
        raise CacheFormatError(f"human_trajectory.poses: expected finite (8, 3) poses, got shape {local.shape}")
    return _human_states(_ego_to_world(pose, local), ego), "human_trajectory"


def _check_vehicle(ego: dict[str, Any], file: str) -> None:
    if ego["vehicle"] is None:
        return
    w, front, rear = ego["vehicle"][:3]
    if max(abs(w - EGO_WIDTH), abs(front - EGO_FRONT), abs(rear - EGO_REAR)) > 1e-6:
        warnings.warn(
            f"{file}: the cache's ego vehicle (width {w}, front {front}, rear {rear}) is not the Chrysler Pacifica the "
            "scorer uses; scores use the Pacifica",
            stacklevel=4,
        )


def cache_to_scene(cache: Any, version: str, file: str = "", token: str | None = None) -> Scene:
    """Build a :class:`Scene` from an unpickled metric cache of ``version`` ("v1_1" or "v2").

    :param cache: the MetricCache stand-in
    :param version: which fields to read ("v1_1" reads only the 7 fields both versions have)
    :param file: the pickle's path (metadata, and the token's fallback)
    :param token: the scene token (default: the pickle path's second-to-last part, as NAVSIM's loader takes it)
    """
    if version not in VERSIONS:
        raise ValueError(f"version must be one of {list(VERSIONS)}, got {version!r}")
    ego = _ego(field(cache, "ego_state", "MetricCache"), "ego_state")
    pose = ego["pose"]
    file = file or str(cache.__dict__.get("file_path") or "")
    _check_vehicle(ego, file)
    lanes, areas, lane_ids, numeric, skipped = _read_map(cache)
    route_tokens = [str(t) for t in field(cache, "route_lane_ids", "MetricCache")]
    route_ids = [lane_ids[t] for t in route_tokens if t in lane_ids]
    path = arg(field(cache, "centerline", "MetricCache"), 0, "centerline (its states)")
    route = np.stack([_se2(q, f"centerline[{i}]")[:2] for i, q in enumerate(path)]) if len(path) else np.zeros((0, 2))
    if len(route) < 2:
        raise CacheFormatError("centerline: needs at least 2 states")
    frames, reds = _read_objects(cache, version)
    agents, notes = _agents(frames, pose)
    lights, unknown_lights = _lights(reds, lane_ids)
    past = None
    if version == "v2":
        past = _trajectory_states(field(cache, "past_human_trajectory", "MetricCache"), "past_human_trajectory")
    past_poses, past_speeds, past_accels, past_source = _past(past, ego)
    reference = ep_reference(field(cache, "trajectory", "MetricCache"), ego["time_us"])
    human, human_source = _human(cache, version, pose, ego, reference)
    parts = str(file).replace("\\", "/").split("/")
    if token is None:
        token = parts[-2] if len(parts) >= 2 else str(file)
    meta: dict[str, Any] = {
        "source": "navsim_metric_cache",
        "token": token,
        "log_name": str(cache.__dict__.get("log_name") or (parts[-4] if len(parts) >= 4 else "")),
        "version": version,
        "timepoint_us": ego["time_us"],
        "file": str(file),
        "human_source": human_source,
        "past_source": past_source,
        **notes,
    }
    mp, st = cache.__dict__.get("map_parameters"), cache.__dict__.get("scene_type")
    if version == "v2" and isinstance(mp, Record):
        meta["map_name"] = str(mp.__dict__.get("map_name", ""))
    if version == "v2" and isinstance(st, Enum):
        meta["scene_frame_type"] = int(st.value)
    if not numeric:
        meta["lane_tokens"] = {str(v): t for t, v in lane_ids.items()}
    extras = {
        "route_lanes_not_in_map": len(route_tokens) - len(route_ids),
        "red_lights_not_in_map": unknown_lights,
        "skipped_map_types": skipped,
    }
    meta.update({k: v for k, v in extras.items() if v})
    ego_state = EgoState(
        pose=pose, speed=float(ego["velocity"][0]), acceleration=float(ego["acceleration"][0]),
        yaw_rate=float(ego["yaw_rate"]), past_poses=past_poses, past_speeds=past_speeds, past_accelerations=past_accels,
    )  # fmt: skip
    scene = Scene(
        scene_id=str(token),
        lanes=lanes,
        drivable_areas=areas,
        ego=ego_state,
        agents=agents,
        route_lane_ids=route_ids,
        route_centerline=route,
        command=_command(route, pose),
        human_states=human,
        traffic_lights=lights,
        scene_type="navsim",
        metadata=meta,
        ep_reference=reference,
    )
    scene.validate()
    return scene
