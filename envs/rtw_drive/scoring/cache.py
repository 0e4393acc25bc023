"""Per-scene caches: everything about a scene that the scorer needs and no plan changes (map masks, lane
polygons, route, agent arrays, the past states HC reads), built once per value of ``route_lanes`` and kept on
the scene object (:func:`get_cache`; the caches of the two values share everything but the on-route mask and
the red on-route connectors), and, per value of ``navsim_compat``, what depends on it (:class:`ScoringVariant`:
the initial states, the reference trajectory's multiplied progress for EP, the human trajectory's scores for
the human filter), built on first use.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from dataclasses import dataclass, field

import numpy as np
import shapely

from rtw_drive.scenes.scene import LIGHT_RED, N_PLAN, N_STATES, Agent, Scene, TrafficLight
from rtw_drive.scoring.aggregation import epdms_multiplier, pdms_multiplier
from rtw_drive.scoring.arc_length import locate_on_line
from rtw_drive.scoring.batch import ON_ROUTE, PAIR_WINDOW_STARTS, Batch, agent_window_bounds, to_world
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
    polygons_mask,
)
from rtw_drive.scoring.metrics import comfort, lane_keeping
from rtw_drive.scoring.passes import open_loop_collisions, score_tracked
from rtw_drive.scoring.pdm_closed import PDMClosedReference, SelectionMap, check_references, pdm_closed_reference
from rtw_drive.scoring.route_lanes import DEFAULT_ROUTE_LANES, check_route_lanes
from rtw_drive.scoring.route_lanes import on_route_lane_ids as _on_route_ids
from rtw_drive.scoring.tracking import ACCEL, HEADING, initial_steering, track, track_reference

_CACHE_KEY = "_rtw_cache"


@dataclass
class ScoringVariant:
    """What a scene's scores depend on besides the plan, for one value of ``navsim_compat`` (and the cache's
    ``route_lanes``)."""

    init: np.ndarray  # (4,) speed, acceleration, yaw rate, steering angle the plans are tracked from
    prev_init: np.ndarray  # (7,) pose (3), speed, acceleration, yaw rate, steering at t = -0.5 s (EC)
    ref_pdms: float  # the reference trajectory's m_ref * progress_ref, PDMS rules (EP's denominator)
    ref_epdms: float  # the same, EPDMS rules
    human: dict[str, float]  # the human trajectory tracked and scored alone: the human filter's input
    reference: PDMClosedReference | None = None  # the scene's PDM-Closed reference (choice per version, proposals)


@dataclass
class SceneCache:
    """Everything about one scene that the scorer needs and that no plan changes, for one value of ``route_lanes``
    (:attr:`route_lanes`; :attr:`route_ids` are its on-route lanes, :mod:`rtw_drive.scoring.route_lanes`)."""

    pose: np.ndarray
    speed: float
    accel: float
    yaw_rate: float
    masks: MultiMask  # drivable, intersection, on-route lanes, near the route centreline (batch.DRIVABLE, ...)
    near_route: SegmentIndex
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
    agent_first_speed: np.ndarray  # speed at the first step present (NC's "stopped" test)
    agent_contact_t0: np.ndarray  # box touches the ego footprint at t = 0 (left out of EPDMS's NC and TTC)
    agent_radius: np.ndarray
    agent_bounds: np.ndarray  # (A, 4) swept bounds of the centres
    agent_rel32: np.ndarray  # (A, 41, 2) float32 centres relative to the ego pose, for culling
    agent_window_bounds: np.ndarray  # (A, W, 4) bounds per time window of the broad phase (batch.agent_window_bounds)
    human_plan: np.ndarray  # (8, 3) ego frame
    human_ol_collide: np.ndarray  # (8,) human waypoint collisions
    past_lon: np.ndarray  # (14,) HC's past longitudinal accelerations (t = -1.5 ... -0.2 s)
    past_heading: np.ndarray  # (14,) and headings
    past_kinematics: np.ndarray  # (16, 4) speed, acceleration, yaw rate at the past poses, and nothing else
    scene: Scene | None = field(default=None, repr=False)
    route_lanes: str = DEFAULT_ROUTE_LANES  # which on-route lanes this cache's masks and red connectors hold
    route_ids: tuple[int, ...] = ()  # those on-route lane ids, in the order PDM-Closed's starting lane reads
    variants: dict = field(default_factory=dict, repr=False)
    given_references: dict = field(default_factory=dict, repr=False)  # see given_reference
    packed: dict = field(default_factory=dict, repr=False)  # rows packed for batching (rtw_drive.scoring.batch)
    build_seconds: float = 0.0

    def variant(self, navsim_compat: bool = True) -> ScoringVariant:
        """The :class:`ScoringVariant` for ``navsim_compat`` (built on first use: tracks and scores the reference
        trajectory and the human trajectory)."""
        key = bool(navsim_compat)
        v = self.variants.get(key)
        if v is None:
            t0 = time.perf_counter()
            v = _build_variant(self, key)
            self.variants[key] = v
            self.build_seconds += time.perf_counter() - t0
        return v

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


def on_route_lane_ids(scene: Scene, route_lanes: str = DEFAULT_ROUTE_LANES) -> set[int]:
    """The on-route lanes and connectors that DDC, TLC and PDM-Closed read under ``route_lanes``
    (:func:`rtw_drive.scoring.route_lanes.on_route_lane_ids`), as a set."""
    return set(_on_route_ids(scene, route_lanes))


def _agent_arrays(agents: list[Agent], pose: np.ndarray) -> dict[str, np.ndarray]:
    n = len(agents)
    if n == 0:
        return {
            "agent_xyhv": np.zeros((0, N_STATES, 4)),
            "agent_valid": np.zeros((0, N_STATES), dtype=bool),
            "agent_hl": np.zeros(0),
            "agent_hw": np.zeros(0),
            "agent_static": np.zeros(0, dtype=bool),
            "agent_first_speed": np.zeros(0),
            "agent_contact_t0": np.zeros(0, dtype=bool),
            "agent_radius": np.zeros(0),
            "agent_bounds": np.zeros((0, 4)),
            "agent_rel32": np.zeros((0, N_STATES, 2), dtype=np.float32),
            "agent_window_bounds": np.zeros((0, len(PAIR_WINDOW_STARTS), 4)),
        }
    xyhv = np.stack([np.asarray(a.states, dtype=np.float64) for a in agents])
    valid = np.stack([np.asarray(a.valid, dtype=bool) for a in agents])
    hl = np.array([a.length / 2.0 for a in agents])
    hw = np.array([a.width / 2.0 for a in agents])
    static = np.array([a.kind == "static" for a in agents], dtype=bool)
    first = np.argmax(valid, axis=1)  # first step present (0 for an agent never present: it takes no part)
    c = ego_box_centers(pose[None])[0]
    a0 = xyhv[:, 0]
    contact_t0 = valid[:, 0] & obb_intersect(
        c[0], c[1], pose[2], EGO_HALF_LENGTH, EGO_HALF_WIDTH, a0[:, 0], a0[:, 1], a0[:, 2], hl, hw
    )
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
        "agent_static": static,
        "agent_first_speed": xyhv[np.arange(n), first, 3],
        "agent_contact_t0": contact_t0,
        "agent_radius": np.hypot(hl, hw),
        "agent_bounds": bounds,
        "agent_rel32": (xyhv[..., :2] - pose[:2]).astype(np.float32),
        "agent_window_bounds": agent_window_bounds(xyhv, valid),
    }


def _red_connectors(scene: Scene, lights: list[TrafficLight], route_ids) -> tuple[list, np.ndarray, np.ndarray]:
    """The on-route connectors (``route_ids``) with a light that is red at some step: polygons, bounds, red steps."""
    lanes = scene.lane_by_id
    route = set(route_ids)
    polys, bounds, steps = [], [], []
    for light in lights:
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


def _on_route_mask(scene: Scene, lane_polys: list, route_ids: tuple[int, ...], bounds) -> GridMask:
    route = set(route_ids)
    return polygons_mask([p for p, lane in zip(lane_polys, scene.lanes, strict=True) if lane.id in route], bounds)


def build_cache(scene: Scene, route_lanes: str = DEFAULT_ROUTE_LANES) -> SceneCache:
    """Build (without storing) the per-scene cache for ``route_lanes``; :func:`get_cache` stores it on the scene."""
    route_lanes = check_route_lanes(route_lanes)
    t0 = time.perf_counter()
    bounds = _region_bounds(scene)
    areas = [area_polygon(a) for a in scene.drivable_areas]
    inter_areas = [p for p, a in zip(areas, scene.drivable_areas, strict=True) if a.kind == "intersection"]
    lane_polys = [lane_polygon(lane) for lane in scene.lanes]
    route_ids = _on_route_ids(scene, route_lanes)
    route = shapely.LineString(np.asarray(scene.route_centerline, dtype=np.float64))
    shapely.prepare(route)
    near_route = SegmentIndex([np.asarray(scene.route_centerline, dtype=np.float64)], bounds,
                              radius=lane_keeping.MAX_DISTANCE, cell=2.0)  # fmt: skip
    # the raster of "within 0.5 m of the route centreline": the buffer's boundary (within 3 mm of the true one)
    # marks the mixed cells, whose points take the exact segment test
    near_buffer = near_route.geometry.buffer(lane_keeping.MAX_DISTANCE, quad_segs=16)
    red_polys, red_bounds, red_steps = _red_connectors(scene, scene.traffic_lights, route_ids)
    past = np.asarray(scene.ego.past_poses, dtype=np.float64)
    speed, accel = float(scene.ego.speed), float(scene.ego.acceleration)
    recorded = (scene.ego.past_speeds, scene.ego.past_accelerations)  # None unless the scene carries them
    past_lon, past_heading = comfort.history_signals(past, speed, accel, *recorded)
    pose = np.asarray(scene.ego.pose, dtype=np.float64)
    start_center = ego_box_centers(pose[None])[0]
    cache = SceneCache(
        pose=pose,
        speed=speed,
        accel=accel,
        yaw_rate=float(scene.ego.yaw_rate),
        masks=MultiMask(
            [
                polygons_mask(areas, bounds),
                polygons_mask(inter_areas, bounds),
                _on_route_mask(scene, lane_polys, route_ids, bounds),
                GridMask(near_buffer, bounds, exact=near_route.exact),
            ]
        ),
        near_route=near_route,
        lane_tree=shapely.STRtree(lane_polys),
        route=route,
        start_progress=float(locate_on_line(route, start_center)),
        red_polys=red_polys,
        red_bounds=red_bounds,
        red_steps=red_steps,
        human_plan=np.asarray(scene.human_plan, dtype=np.float64),
        human_ol_collide=np.zeros(N_PLAN, dtype=bool),
        past_lon=past_lon,
        past_heading=past_heading,
        past_kinematics=np.stack(comfort.past_kinematics(past, speed, accel, *recorded), axis=-1),
        scene=scene,
        route_lanes=route_lanes,
        route_ids=route_ids,
        **_agent_arrays(scene.agents, pose),
    )
    cache.human_ol_collide = open_loop_collisions(Batch([cache]), np.zeros(1, dtype=np.int64), cache.human_plan[None],
                                                  cache.pose[None])[0]  # fmt: skip
    cache.packed.clear()  # packed before the human plan's collisions were known
    cache.build_seconds = time.perf_counter() - t0
    return cache


def _with_route_lanes(base: SceneCache, route_lanes: str) -> SceneCache:
    """``base`` (a cache of the same scene for another ``route_lanes``) with the on-route mask, the red on-route
    connectors and the route ids of ``route_lanes``; everything else is shared."""
    t0 = time.perf_counter()
    scene = base.scene
    route_ids = _on_route_ids(scene, route_lanes)
    if set(route_ids) == set(base.route_ids):
        masks, red = base.masks, (base.red_polys, base.red_bounds, base.red_steps)
    else:
        lane_polys = list(base.lane_tree.geometries)
        mask = _on_route_mask(scene, lane_polys, route_ids, _region_bounds(scene))
        masks = base.masks.with_mask(ON_ROUTE, mask)
        red = _red_connectors(scene, scene.traffic_lights, route_ids)
    out = dataclasses.replace(base, masks=masks, red_polys=red[0], red_bounds=red[1], red_steps=red[2],
                              route_lanes=route_lanes, route_ids=route_ids, variants={}, given_references={},
                              packed={})  # fmt: skip
    out.build_seconds = time.perf_counter() - t0
    return out


def cache_with_agents(
    scene: Scene,
    agents: list[Agent],
    traffic_lights: list[TrafficLight] | None = None,
    route_lanes: str = DEFAULT_ROUTE_LANES,
) -> SceneCache:
    """A copy of the scene's cache for ``route_lanes`` with other agents (and, if given, other traffic lights),
    sharing its map (for scoring against a forecast of the scene, as PDM-Closed's selection does); never stored
    on the scene."""
    base = get_cache(scene, route_lanes)
    changes: dict = dict(_agent_arrays(list(agents), base.pose), variants={}, given_references={}, packed={},
                         build_seconds=0.0)  # fmt: skip
    if traffic_lights is not None:
        red = _red_connectors(scene, list(traffic_lights), base.route_ids)
        changes.update(zip(("red_polys", "red_bounds", "red_steps"), red, strict=True))
    return dataclasses.replace(base, **changes)


def initial_state(cache: SceneCache, navsim_compat: bool = True) -> np.ndarray:
    """(4,) speed, acceleration, yaw rate and steering angle at t = 0 that plans are tracked from: NAVSIM's logs
    carry neither yaw rate nor steering, so both start at 0 (quirk 3); corrected, the scene's yaw rate and the
    steering angle that gives it (:func:`~rtw_drive.scoring.tracking.initial_steering`)."""
    if navsim_compat:
        return np.array([cache.speed, cache.accel, 0.0, 0.0])
    steer = float(initial_steering(np.array(cache.speed), np.array(cache.yaw_rate)))
    return np.array([cache.speed, cache.accel, cache.yaw_rate, steer])


def _previous_state(cache: SceneCache, navsim_compat: bool) -> np.ndarray:
    """(7,) the ego state 0.5 s earlier (the previous plan's start, for EC): pose, speed, acceleration, yaw rate,
    steering (yaw rate and steering 0 as NAVSIM's logs, unless corrected)."""
    past = np.asarray(cache.scene.ego.past_poses, dtype=np.float64)
    k = len(past) - 1 - 5  # t = -0.5 s
    speed, accel, yaw_rate = cache.past_kinematics[k]
    if navsim_compat:
        yaw_rate, steer = 0.0, 0.0
    else:
        steer = float(initial_steering(np.array(speed), np.array(yaw_rate)))
    return np.array([*past[k], speed, accel, yaw_rate, steer])


def track_scene_plans(cache: SceneCache, plans: np.ndarray, navsim_compat: bool = True) -> np.ndarray:
    """(G, 41, 9) tracked states of (G, 8, 3) ego-frame plans of one scene, from its initial state."""
    plans = np.asarray(plans, dtype=np.float64)
    init = initial_state(cache, navsim_compat)
    n = len(plans)
    world = to_world(cache.pose[None, None, :], plans)
    return track(world, cache.pose, *(np.full(n, v) for v in init), navsim_compat=navsim_compat)


def _build_variant(cache: SceneCache, navsim_compat: bool) -> ScoringVariant:
    init = initial_state(cache, navsim_compat)
    reference, ref_pdms, ref_epdms = _score_references(cache, init, navsim_compat)
    return ScoringVariant(
        init=init,
        prev_init=_previous_state(cache, navsim_compat),
        ref_pdms=ref_pdms,
        ref_epdms=ref_epdms,
        human=_score_human(cache, navsim_compat),
        reference=reference,
    )


def _tracker(cache: SceneCache, init: np.ndarray, navsim_compat: bool):
    """The scorer's tracker for (K, 41, 3) world-frame reference poses of this scene, from ``init``."""

    def track_poses(poses: np.ndarray) -> np.ndarray:
        k = len(poses)
        return track_reference(poses, *(np.full(k, v) for v in init), start_pose=cache.pose, navsim_compat=navsim_compat)

    return track_poses


def _reference_scores(
    cache: SceneCache, init: np.ndarray, navsim_compat: bool, proposals: np.ndarray | None = None
) -> tuple[PDMClosedReference, float, float]:
    """The PDM-Closed reference (:mod:`rtw_drive.scoring.pdm_closed`; among ``proposals`` if given) and EP's
    m_ref * progress_ref of its PDMS and EPDMS picks, tracked from ``init`` as the plans are and scored on the
    scene's real future."""
    ref = pdm_closed_reference(
        cache.scene,
        _tracker(cache, init, navsim_compat),
        lambda states: comfort.comfort(states[..., ACCEL], None, states[..., HEADING]),
        proposals=proposals,
        pdms_ep_rule="pdms" if navsim_compat else "epdms",
        selection_map=SelectionMap.from_scene(cache.scene, cache.lane_tree.geometries, route_lanes=cache.route_lanes),
        route_lanes=cache.route_lanes,
    )
    raw = score_tracked(cache, ref.states[[ref.choice["pdms"], ref.choice["epdms"]]], history=False)
    mp, me = pdms_multiplier(raw) * raw["progress"], epdms_multiplier(raw) * raw["progress"]
    return ref, float(mp[0]), float(me[1])


def _score_references(cache: SceneCache, init: np.ndarray, navsim_compat: bool) -> tuple[PDMClosedReference, float, float]:
    """The scene's own PDM-Closed reference and its m_ref * progress_ref (PDMS, EPDMS rules); a scene that
    stores its reference (``scene.ep_reference``, e.g. imported from a NAVSIM metric cache) uses that one."""
    stored = getattr(cache.scene, "ep_reference", None)
    if stored is not None:
        return _reference_scores(cache, init, navsim_compat, proposals=np.asarray(stored, dtype=np.float64)[None])
    return _reference_scores(cache, init, navsim_compat)


#: Given candidate sets kept per scene cache (see :func:`given_reference`).
_GIVEN_KEEP = 8


def given_reference(cache: SceneCache, references: np.ndarray, navsim_compat: bool) -> tuple[PDMClosedReference, float, float]:
    """:func:`_score_references` with PDM-Closed's selection run on given (K, 41, 3) world-frame candidates (K = 1:
    that trajectory is the reference); kept on the cache (one per ``route_lanes``) per candidate set."""
    arr = check_references(references)
    key = (hashlib.sha1(arr.tobytes()).hexdigest(), arr.shape, bool(navsim_compat))
    hit = cache.given_references.pop(key, None)
    if hit is None:
        hit = _reference_scores(cache, initial_state(cache, navsim_compat), navsim_compat, proposals=arr)
    cache.given_references[key] = hit  # most recently used last; the oldest go beyond _GIVEN_KEEP
    while len(cache.given_references) > _GIVEN_KEEP:
        cache.given_references.pop(next(iter(cache.given_references)))
    return hit


def _score_human(cache: SceneCache, navsim_compat: bool) -> dict[str, float]:
    """The human trajectory as a plan, tracked and scored alone (no history: HC = 1; no reference: EP = 1), with
    the EPDMS rules: the human filter's input."""
    states = track_scene_plans(cache, cache.human_plan[None], navsim_compat)
    raw = score_tracked(cache, states, history=False)
    return {
        "nc": float(raw["nc_epdms"][0]),
        "dac": float(raw["dac"][0]),
        "ddc": float(raw["ddc"][0]),
        "tlc": float(raw["tlc"][0]),
        "ep": 1.0,
        "ttc": float(raw["ttc_epdms"][0]),
        "lk": float(raw["lk"][0]),
        "hc": 1.0,
    }


def scene_fingerprint(scene: Scene) -> tuple:
    """The scene's parts, by reference: a cache built before parts were added or replaced is rebuilt
    (:func:`same_fingerprint`). Arrays changed in place are not detected; call :func:`clear_cache` after such an
    edit."""
    return (
        tuple(scene.agents),
        tuple(scene.lanes),
        tuple(scene.drivable_areas),
        tuple(scene.traffic_lights),
        scene.ego,
        scene.human_states,
        scene.route_centerline,
        tuple(scene.route_lane_ids),
    )


def same_fingerprint(a: tuple, b: tuple) -> bool:
    """Whether two :func:`scene_fingerprint` hold the same parts: the same objects (Python compares identical
    references without calling their ``__eq__``), or objects equal field by field; a part whose comparison is
    undefined (arrays of different values) counts as changed."""
    try:
        return bool(a == b)
    except (ValueError, TypeError):
        return False


def stored_caches(scene: Scene) -> dict[str, SceneCache]:
    """The scene's stored caches by ``route_lanes`` ({} when none is stored or the scene changed since)."""
    entry = scene.__dict__.get(_CACHE_KEY)
    if entry is None or not isinstance(entry[1], dict) or not same_fingerprint(entry[0], scene_fingerprint(scene)):
        return {}
    return {k: c for k, c in entry[1].items() if c is not None}  # a copied scene's caches come back as None


def get_cache(scene: Scene, route_lanes: str = DEFAULT_ROUTE_LANES) -> SceneCache:
    """The scene's cache for ``route_lanes``, built on first use and kept on the scene object (the second value's
    cache is derived from the first's, sharing all but its on-route parts)."""
    route_lanes = check_route_lanes(route_lanes)
    entry = scene.__dict__.get(_CACHE_KEY)
    if entry is not None and isinstance(entry[1], dict):  # the common case, without copying the stored dict
        cache = entry[1].get(route_lanes)
        if cache is not None and same_fingerprint(entry[0], scene_fingerprint(scene)):
            return cache
    caches = stored_caches(scene)
    cache = caches.get(route_lanes)
    if cache is None:
        cache = _with_route_lanes(next(iter(caches.values())), route_lanes) if caches else build_cache(scene, route_lanes)
        caches[route_lanes] = cache
        scene.__dict__[_CACHE_KEY] = (scene_fingerprint(scene), caches)
    return cache


def clear_cache(scene: Scene) -> None:
    """Drop the scene's cache (call after changing a scene in place)."""
    scene.__dict__.pop(_CACHE_KEY, None)


def reference_progress(
    caches: list[SceneCache], scene_ids: np.ndarray, references, n_scenes: int, navsim_compat: bool = True
) -> tuple[np.ndarray, np.ndarray] | None:
    """EP's m_ref * progress_ref (PDMS, EPDMS) per cache with given references, or None when none are given.

    :param caches: the caches of the scenes in use
    :param scene_ids: the index of each cache's scene in the caller's scene list
    :param references: None, or one entry per scene of the caller's list: None (the scene's own PDM-Closed
        reference) or (K, 41, 3) world-frame candidate references (see :func:`given_reference`)
    :param n_scenes: length of the caller's scene list
    """
    if references is None:
        return None
    if isinstance(references, np.ndarray) or len(references) != n_scenes:
        raise ValueError(f"references must be a sequence of {n_scenes} entries (one per scene: None or a (K, 41, 3) "
                         f"array), got {type(references).__name__} of length {len(references)}")  # fmt: skip
    ref_p, ref_e = np.zeros(len(caches)), np.zeros(len(caches))
    for j, (cache, i) in enumerate(zip(caches, scene_ids, strict=True)):
        given = references[int(i)]
        if given is None:
            v = cache.variant(navsim_compat)
            ref_p[j], ref_e[j] = v.ref_pdms, v.ref_epdms
        else:
            _, ref_p[j], ref_e[j] = given_reference(cache, given, navsim_compat)
    return ref_p, ref_e


def reference_trajectory(
    scene: Scene,
    references: np.ndarray | None = None,
    *,
    navsim_compat: bool = True,
    route_lanes: str = DEFAULT_ROUTE_LANES,
) -> PDMClosedReference:
    """The reference trajectory EP scores ``scene``'s plans against (docs/scoring.md section 4): PDM-Closed's,
    or the one its selection picks among given ``references`` ((K, 41, 3) world-frame rear-axle poses at 10 Hz),
    with the on-route lanes of ``route_lanes`` (its starting lane, red connectors and selection scores).

    :return: the candidates, their tracked states and selection scores, and the choice per version
        (``choice["pdms"]``: NAVSIM v1.1's, the reference of PDMS; ``choice["epdms"]``: v2's, of EPDMS)
    """
    cache = get_cache(scene, route_lanes)
    if references is None:
        return cache.variant(bool(navsim_compat)).reference
    return given_reference(cache, references, bool(navsim_compat))[0]
