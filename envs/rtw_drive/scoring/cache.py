"""Per-scene caches: everything about a scene that the scorer needs and no plan changes (map masks, lane
polygons, route, agent arrays, the scores of the reference proposals and of the human trajectory), built
once and kept on the scene object (:func:`get_cache`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from rtw_drive.scenes.scene import LIGHT_RED, N_PLAN, N_STATES, Scene
from rtw_drive.scoring.aggregation import _comfort_inputs, _epdms_sub, _finish
from rtw_drive.scoring.batch import _Batch, _states_from_human
from rtw_drive.scoring.geometry import (
    EGO_HALF_LENGTH,
    EGO_HALF_WIDTH,
    GridMask,
    MultiMask,
    SegmentIndex,
    area_polygon,
    ego_box_centers,
    lane_polygon,
    obb_intersect,
    wrap_angle,
)
from rtw_drive.scoring.metrics import (
    aggregate,
    comfort,
    lane_keeping,
)
from rtw_drive.scoring.passes import _open_loop_collisions, _score_group
from rtw_drive.scoring.proposals import reference_proposals
from rtw_drive.scoring.tracking import (
    initial_steering,
    track_reference,
)

_CACHE_KEY = "_rtw_cache"


@dataclass
class SceneCache:
    """Everything about one scene that the scorer needs and that no plan changes."""

    pose: np.ndarray
    speed: float
    accel: float
    yaw_rate: float
    steering: float
    masks: MultiMask  # drivable union, intersection, same-direction lanes, near a centreline (in that order)
    near_centerline: SegmentIndex
    lane_tree: shapely.STRtree
    route: shapely.LineString
    start_progress: float
    red_polys: list
    red_bounds: np.ndarray  # (R, 4)
    red_steps: np.ndarray  # (R, 41) bool
    agent_xyhv: np.ndarray  # (A, 41, 4)
    agent_valid: np.ndarray  # (A, 41)
    agent_hl: np.ndarray  # (A,)
    agent_hw: np.ndarray
    agent_static: np.ndarray
    agent_radius: np.ndarray
    agent_bounds: np.ndarray  # (A, 4) swept bounds of the centres
    agent_rel32: np.ndarray  # (A, 41, 2) float32 centres relative to the ego pose, for culling
    human_plan: np.ndarray  # (8, 3) ego frame
    human_ol_collide: np.ndarray  # (8,) human waypoint collisions
    past_lon: np.ndarray
    past_lat: np.ndarray
    past_heading: np.ndarray
    prev_state: np.ndarray  # (6,) pose, speed, accel, yaw rate at t = -0.5 s
    best_progress: float = 0.0
    best_progress_epdms: float = 0.0
    human: dict = field(default_factory=dict)
    build_seconds: float = 0.0

    def __reduce__(self):
        # not pickled (prepared geometries and closures): a pickled scene rebuilds its cache on first use
        return (_dropped_cache, ())


def _dropped_cache() -> None:
    return None


def _region_bounds(scene: Scene) -> tuple[float, float, float, float]:
    """Raster bounds: a square around the ego large enough for any plausible 4 s of motion."""
    radius = max(60.0, 4.0 * abs(float(scene.ego.speed)) + 50.0)
    x, y = scene.ego.pose[:2]
    return (x - radius, y - radius, x + radius, y + radius)


def _same_direction_region(scene: Scene, route: shapely.LineString) -> shapely.Geometry:
    """Union of the lane-polygon pieces whose centreline runs in the route's direction (see metrics.direction)."""
    pieces = []
    for lane in scene.lanes:
        c = np.asarray(lane.centerline, dtype=np.float64)
        if lane.left_boundary is not None and lane.right_boundary is not None:
            poly = lane_polygon(lane)
            seg_ok = _segment_same_direction(c, route)
            if seg_ok.all():
                pieces.append(poly)
            elif seg_ok.any():
                quads = _segment_quads(c, np.asarray(lane.width), seg_ok)
                pieces.append(shapely.intersection(poly, shapely.union_all(quads).buffer(1.0)))
            continue
        seg_ok = _segment_same_direction(c, route)
        if seg_ok.any():
            pieces.extend(_segment_quads(c, np.asarray(lane.width), seg_ok))
    if not pieces:
        return shapely.Polygon()
    region = shapely.union_all(pieces)
    return region if region.is_valid else shapely.make_valid(region)


def _segment_same_direction(c: np.ndarray, route: shapely.LineString) -> np.ndarray:
    d = np.diff(c, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    mid = (c[:-1] + c[1:]) / 2.0
    s = shapely.line_locate_point(route, shapely.points(mid))
    a = shapely.line_interpolate_point(route, np.maximum(s - 0.25, 0.0))
    b = shapely.line_interpolate_point(route, s + 0.25)
    ra, rb = shapely.get_coordinates(a), shapely.get_coordinates(b)
    route_heading = np.arctan2(rb[:, 1] - ra[:, 1], rb[:, 0] - ra[:, 0])
    return np.abs(wrap_angle(heading - route_heading)) < np.pi / 2


def _segment_quads(c: np.ndarray, width: np.ndarray, keep: np.ndarray) -> list:
    from rtw_drive.scoring.geometry import _offset_polyline

    left = _offset_polyline(c, width / 2.0)
    right = _offset_polyline(c, -width / 2.0)
    j = np.flatnonzero(keep)
    rings = np.stack([left[j], left[j + 1], right[j + 1], right[j]], axis=1)  # (K, 4, 2)
    quads = shapely.polygons(rings)
    bad = ~shapely.is_valid(quads)
    if bad.any():
        quads[bad] = shapely.make_valid(quads[bad])
    return list(quads)


def _agent_arrays(scene: Scene) -> dict[str, np.ndarray]:
    n = len(scene.agents)
    if n == 0:
        return {
            "agent_xyhv": np.zeros((0, N_STATES, 4)),
            "agent_valid": np.zeros((0, N_STATES), dtype=bool),
            "agent_hl": np.zeros(0),
            "agent_hw": np.zeros(0),
            "agent_static": np.zeros(0, dtype=bool),
            "agent_radius": np.zeros(0),
            "agent_bounds": np.zeros((0, 4)),
            "agent_rel32": np.zeros((0, N_STATES, 2), dtype=np.float32),
        }
    xyhv = np.stack([np.asarray(a.states, dtype=np.float64) for a in scene.agents])
    valid = np.stack([np.asarray(a.valid, dtype=bool) for a in scene.agents])
    hl = np.array([a.length / 2.0 for a in scene.agents])
    hw = np.array([a.width / 2.0 for a in scene.agents])
    radius = np.hypot(hl, hw)
    xs = np.where(valid, xyhv[..., 0], np.nan)
    ys = np.where(valid, xyhv[..., 1], np.nan)
    with np.errstate(all="ignore"):
        bounds = np.stack([np.nanmin(xs, 1), np.nanmin(ys, 1), np.nanmax(xs, 1), np.nanmax(ys, 1)], axis=-1)
    bounds = np.where(np.isfinite(bounds), bounds, np.array([np.inf, np.inf, -np.inf, -np.inf]))
    return {
        "agent_xyhv": xyhv,
        "agent_valid": valid,
        "agent_hl": hl,
        "agent_hw": hw,
        "agent_static": np.array([a.kind == "static" for a in scene.agents], dtype=bool),
        "agent_radius": radius,
        "agent_bounds": bounds,
        "agent_rel32": np.zeros((n, N_STATES, 2), dtype=np.float32),
    }


def _red_connectors(scene: Scene) -> tuple[list, np.ndarray, np.ndarray]:
    lanes = scene.lane_by_id
    route = set(scene.route_lane_ids)
    polys, bounds, steps = [], [], []
    for light in scene.traffic_lights:
        lane = lanes.get(light.lane_id)
        red = np.asarray(light.states) == LIGHT_RED
        if lane is None or not lane.is_connector or light.lane_id not in route or not red.any():
            continue
        poly = lane_polygon(lane)
        shapely.prepare(poly)
        polys.append(poly)
        bounds.append(shapely.bounds(poly))
        steps.append(red)
    if not polys:
        return [], np.zeros((0, 4)), np.zeros((0, N_STATES), dtype=bool)
    return polys, np.stack(bounds), np.stack(steps)


def _past_signals(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    past = np.asarray(scene.ego.past_poses, dtype=np.float64)
    speed, accel, yaw_rate = comfort.past_kinematics(past, float(scene.ego.speed), float(scene.ego.acceleration))
    lat = speed * yaw_rate
    k = len(past) - 1 - 5  # index of t = -0.5 s
    prev = np.array([*past[k], speed[k], accel[k], yaw_rate[k]])
    return accel, lat, past[:-1, 2], prev


def build_cache(scene: Scene) -> SceneCache:
    """Build (without storing) the per-scene cache; :func:`get_cache` stores it on the scene."""
    import time

    t0 = time.perf_counter()
    bounds = _region_bounds(scene)
    drivable_geom = shapely.union_all([area_polygon(a) for a in scene.drivable_areas])
    lane_polys = [lane_polygon(lane) for lane in scene.lanes]
    connectors = [p for p, lane in zip(lane_polys, scene.lanes, strict=True) if lane.is_connector]
    inter_areas = [area_polygon(a) for a in scene.drivable_areas if a.kind == "intersection"]
    inter_geom = shapely.union_all(inter_areas + connectors) if (inter_areas or connectors) else shapely.Polygon()
    route = shapely.LineString(np.asarray(scene.route_centerline, dtype=np.float64))
    shapely.prepare(route)
    near_index = SegmentIndex(
        [np.asarray(lane.centerline, dtype=np.float64) for lane in scene.lanes],
        bounds,
        radius=lane_keeping.MAX_DISTANCE,
        cell=2.0,
    )
    # the raster of "within 0.5 m of a centreline": the buffer's boundary (within 3 mm of the true one) marks
    # the mixed cells, whose points take the exact segment test
    near_buffer = near_index.geometry.buffer(lane_keeping.MAX_DISTANCE, quad_segs=16)
    red_polys, red_bounds, red_steps = _red_connectors(scene)
    past_lon, past_lat, past_heading, prev = _past_signals(scene)
    speed, yaw_rate = float(scene.ego.speed), float(scene.ego.yaw_rate)
    pose = np.asarray(scene.ego.pose, dtype=np.float64)
    start_center = ego_box_centers(pose[None])[0]
    cache = SceneCache(
        pose=pose,
        speed=speed,
        accel=float(scene.ego.acceleration),
        yaw_rate=yaw_rate,
        steering=float(initial_steering(np.array(speed), np.array(yaw_rate))),
        masks=MultiMask(
            [
                GridMask(drivable_geom, bounds),
                GridMask(inter_geom, bounds),
                GridMask(_same_direction_region(scene, route), bounds),
                GridMask(near_buffer, bounds, exact=near_index.exact),
            ]
        ),
        near_centerline=near_index,
        lane_tree=shapely.STRtree(lane_polys),
        route=route,
        start_progress=float(shapely.line_locate_point(route, shapely.Point(*start_center))),
        red_polys=red_polys,
        red_bounds=red_bounds,
        red_steps=red_steps,
        human_plan=np.asarray(scene.human_plan, dtype=np.float64),
        human_ol_collide=np.zeros(N_PLAN, dtype=bool),
        past_lon=past_lon,
        past_lat=past_lat,
        past_heading=past_heading,
        prev_state=prev,
        **_agent_arrays(scene),
    )
    cache.agent_rel32 = (cache.agent_xyhv[..., :2] - pose[:2]).astype(np.float32)
    _ignore_initial_contacts(cache)
    cache.human_ol_collide = _open_loop_collisions(_Batch([cache]), np.zeros(1, dtype=np.int64), cache.human_plan[None],
                                                   cache.pose[None])[0]  # fmt: skip
    _score_references(scene, cache)
    _score_human_into(scene, cache)
    cache.build_seconds = time.perf_counter() - t0
    return cache


def _ignore_initial_contacts(cache: SceneCache) -> None:
    """Agents in contact with the ego at t = 0 are ignored (made invalid for the scorer)."""
    if not len(cache.agent_hl):
        return
    c = ego_box_centers(cache.pose[None])[0]
    a = cache.agent_xyhv[:, 0]
    hit = obb_intersect(
        c[0], c[1], cache.pose[2], EGO_HALF_LENGTH, EGO_HALF_WIDTH, a[:, 0], a[:, 1], a[:, 2], cache.agent_hl, cache.agent_hw
    )
    hit &= cache.agent_valid[:, 0]
    if hit.any():
        cache.agent_valid = cache.agent_valid.copy()
        cache.agent_valid[hit] = False


def _fingerprint(scene: Scene) -> tuple:
    """Cheap identity of the scene's parts: a cache built before parts were added or replaced is rebuilt.
    (Arrays changed in place are not detected; call :func:`clear_cache` after such an edit.)"""
    return (
        tuple(map(id, scene.agents)),
        tuple(map(id, scene.lanes)),
        tuple(map(id, scene.drivable_areas)),
        tuple(map(id, scene.traffic_lights)),
        id(scene.ego),
        id(scene.human_states),
        id(scene.route_centerline),
        tuple(scene.route_lane_ids),
    )


def get_cache(scene: Scene) -> SceneCache:
    """The scene's cache, built on first use and kept on the scene object."""
    entry = scene.__dict__.get(_CACHE_KEY)
    key = _fingerprint(scene)
    if entry is None or entry[0] != key or entry[1] is None:
        entry = (key, build_cache(scene))
        scene.__dict__[_CACHE_KEY] = entry
    return entry[1]


def clear_cache(scene: Scene) -> None:
    """Drop the scene's cache (call after changing a scene in place)."""
    scene.__dict__.pop(_CACHE_KEY, None)


def _score_references(scene: Scene, cache: SceneCache) -> None:
    ref = reference_proposals(scene)
    n = len(ref)
    states = track_reference(
        ref, np.full(n, cache.speed), np.full(n, cache.accel), np.full(n, cache.yaw_rate), np.full(n, cache.steering),
        start_pose=cache.pose,
    )  # fmt: skip
    raw = _score_group(cache, states, light=True)
    safe = (raw["nc"] > 0) & (raw["dac"] > 0)
    safe_e = safe & (raw["ddc"] > 0) & (raw["tlc"] > 0)
    cache.best_progress = float(np.max(np.where(safe, raw["progress"], 0.0), initial=0.0))
    cache.best_progress_epdms = float(np.max(np.where(safe_e, raw["progress"], 0.0), initial=0.0))


def _score_human_into(scene: Scene, cache: SceneCache) -> None:
    states = _states_from_human(scene.human_states)[None]
    raw = _score_group(cache, states)
    lon, lat, head = _comfort_inputs(states)
    c = comfort.comfort(lon, lat, head)
    hc = comfort.history_comfort(cache.past_lon[None], cache.past_lat[None], cache.past_heading[None], lon, lat, head)
    out = _finish(raw, np.array([cache.best_progress]), np.array([cache.best_progress_epdms]), hc, np.ones(1), c)
    out["epdms"] = aggregate.epdms(**_epdms_sub(out))  # the human is not filtered against itself
    cache.human = {k: float(v[0]) for k, v in out.items()}
