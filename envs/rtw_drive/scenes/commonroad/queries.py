"""NAVSIM-style queries from CommonRoad files: :func:`load_commonroad` and the entry point of
``rtw_drive/CommonRoad-v0`` (the choices are documented in :mod:`rtw_drive.scenes.commonroad`).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rtw_drive.scenes.commonroad.drivable import MAP_TOLERANCE, check_tolerance
from rtw_drive.scenes.commonroad.headings import check_heading, heading_stats, motion_headings, use_motion
from rtw_drive.scenes.commonroad.map import _Map, _wrap
from rtw_drive.scenes.commonroad.reader import (
    TIME_STEP_CHECKS,
    CommonRoadImportError,
    _read,
    _resample,
    _shape_size,
    _track,
    _xml_states,
)
from rtw_drive.scenes.commonroad.reader import check_time_step as _check_time_step
from rtw_drive.scenes.commonroad.route import _command, _route
from rtw_drive.scenes.scene import (
    DT,
    LIGHT_GREEN,
    LIGHT_RED,
    LIGHT_UNKNOWN,
    LIGHT_YELLOW,
    N_PAST,
    N_STATES,
    Agent,
    EgoState,
    Lane,
    Scene,
    TrafficLight,
)
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR

if TYPE_CHECKING:
    from rtw_drive.env import DrivingEnv


#: rear axle -> box centre of the Pacifica
_CENTER_OFFSET = (EGO_FRONT - EGO_REAR) / 2.0

_VEHICLE_TYPES = {"CAR", "TRUCK", "BUS", "PRIORITY_VEHICLE", "PARKED_VEHICLE", "TAXI", "MOTORCYCLE", "TRAIN"}
_EGO_TYPES = {"CAR", "TRUCK", "BUS", "PRIORITY_VEHICLE", "TAXI"}
_AGENT_KIND = {"BICYCLE": "cyclist", "PEDESTRIAN": "pedestrian"}
_STATIC_SUBTYPE = {"CONSTRUCTION_ZONE": "barrier", "ROAD_BOUNDARY": "barrier", "MEDIAN_STRIP": "barrier"}
_LIGHT_STATE = {"GREEN": LIGHT_GREEN, "YELLOW": LIGHT_YELLOW, "RED": LIGHT_RED, "RED_YELLOW": LIGHT_RED}


def _light_states(light: Any, t0: float, dt: float) -> np.ndarray:
    out = np.empty(N_STATES, dtype=np.int64)
    for k in range(N_STATES):
        step = round((t0 + k * DT) / dt)
        try:
            state = light.get_state_at_time_step(step)
            out[k] = _LIGHT_STATE.get(state.name, LIGHT_UNKNOWN)
        except Exception:  # inactive / malformed cycle
            out[k] = LIGHT_UNKNOWN
    return out


def _file_queries(
    path: Path,
    min_past: float,
    future: float,
    stride: float,
    crop_radius: float,
    max_queries: int | None,
    check_time_step_mode: str = "raise",
    map_tolerance: float = MAP_TOLERANCE,
    heading: str = "auto",
) -> list[Scene]:
    scenario = _read(path)
    dt = float(scenario.dt)
    cmap = _Map(scenario, path, map_tolerance)
    obstacles = []
    xml_cache: dict[str, Any] = {}

    def xml_states() -> Any:
        if "states" not in xml_cache:
            xml_cache["states"] = _xml_states(path)
        return xml_cache["states"]

    for ob in list(scenario.dynamic_obstacles) + list(scenario.static_obstacles):
        try:
            length, width = _shape_size(ob.obstacle_shape)
            times, states = _track(ob, dt, xml_states)
        except Exception as exc:
            warnings.warn(f"{path}: skipping obstacle {ob.obstacle_id} ({exc})")
            continue
        obstacles.append((ob, length, width, times, states))
    moving = [(o[3], o[4]) for o in obstacles if o[0].obstacle_type.name in _VEHICLE_TYPES]
    ratio = _check_time_step(path, dt, moving, check_time_step_mode)
    # recorded headings against the direction of travel of the recorded positions (rtw_drive.scenes.commonroad.headings)
    stats = heading_stats(moving)
    from_motion = use_motion(heading, stats)
    if from_motion:
        for k, (ob, length, width, times, states) in enumerate(obstacles):
            states = states.copy()
            states[:, 2] = motion_headings(times, states)
            obstacles[k] = (ob, length, width, times, states)
    heading_meta: dict[str, Any] = {"heading_source": "motion" if from_motion else "recorded"}
    for key in ("heading_bias_deg", "heading_error_deg", "heading_error_p95_deg"):
        heading_meta[key] = None if stats[key] is None else round(float(stats[key]), 4)
    candidates = [o for o in obstacles if o[0].obstacle_type.name in _EGO_TYPES and len(o[3]) > 1]
    if not candidates:
        raise CommonRoadImportError(f"{path}: no usable vehicle (no car, truck or bus with a recorded trajectory)")
    longest = max(o[3][-1] - o[3][0] for o in candidates)
    horizon = (N_STATES - 1) * DT
    if future < horizon - 1e-9:
        raise ValueError(f"future must be at least {horizon} s (the scoring horizon), got {future}")
    scenes: list[Scene] = []
    base = str(scenario.scenario_id)
    eps = 1e-6
    for ob, length, width, times, states in candidates:
        t_first = times[0] + min_past
        t_last = times[-1] - future
        if t_last < t_first - eps:
            continue
        for t0 in np.arange(t_first, t_last + eps, stride):
            t0 = round(float(t0) / dt) * dt if abs(round(t0 / dt) * dt - t0) < 1e-6 else float(t0)
            scene = _make_query(path, base, cmap, obstacles, ob, times, states, t0, dt, crop_radius)
            if scene is not None:
                # the recorded vehicle's own size (the scorer's ego is the Pacifica whatever it is)
                scene.metadata["ego_length"], scene.metadata["ego_width"] = float(length), float(width)
                scene.metadata["time_step_ratio"] = round(ratio, 4) if np.isfinite(ratio) else None
                scene.metadata.update(heading_meta)
                scenes.append(scene)
            if max_queries is not None and len(scenes) >= max_queries:
                return scenes
    if not scenes:
        raise CommonRoadImportError(
            f"{path}: no usable vehicle: none has {min_past:g} s of past and {future:g} s of future on the map "
            f"(longest vehicle track: {longest:.1f} s)"
        )
    return scenes


def _ego_rates(times: np.ndarray, states: np.ndarray, t0: float, half_window: float = 0.5) -> tuple[float, float]:
    """The ego's longitudinal acceleration and yaw rate at ``t0``: slopes of least-squares lines through the
    recorded speed and heading over ``t0 +- half_window`` (at 10 Hz, clamped to the recording). Recordings carry
    no acceleration and their speeds and headings are noisy at 10 Hz; a one-step difference of them is mostly
    noise (up to 7 m/s^2 on the NGSIM files), and the scorer starts the LQR tracker from this state."""
    window = t0 + DT * np.arange(-round(half_window / DT), round(half_window / DT) + 1)
    window = window[(window >= times[0] - 1e-6) & (window <= times[-1] + 1e-6)]
    if len(window) < 2:
        return 0.0, 0.0
    sampled, _ = _resample(times, states, window)
    acc, yaw_rate = np.polyfit(window - t0, sampled[:, [3, 2]], 1)[0]
    return float(acc), float(yaw_rate)


def _make_query(
    path: Path,
    base: str,
    cmap: _Map,
    obstacles: list,
    ego_ob: Any,
    times: np.ndarray,
    states: np.ndarray,
    t0: float,
    dt: float,
    crop_radius: float,
) -> Scene | None:
    future_t = t0 + DT * np.arange(N_STATES)
    past_t = t0 + DT * np.arange(-(N_PAST - 1), 1)
    fut, _ = _resample(times, states, future_t)
    past, past_valid = _resample(times, states, past_t)
    # where less history was recorded than 1.5 s, extrapolate backwards at the first recorded velocity
    if not past_valid.all():
        first = int(np.argmax(past_valid))
        v = past[first, 3]
        h = past[first, 2]
        back = (past_t[first] - past_t[:first])[:, None]
        past[:first, :2] = past[first, :2] - back * v * np.array([np.cos(h), np.sin(h)])
        past[:first, 2] = h
        past[:first, 3] = v
    offset = _CENTER_OFFSET * np.stack([np.cos(fut[:, 2]), np.sin(fut[:, 2])], axis=1)
    human = fut.copy()
    human[:, :2] -= offset
    past_axle = past[:, :3].copy()
    past_axle[:, :2] -= _CENTER_OFFSET * np.stack([np.cos(past[:, 2]), np.sin(past[:, 2])], axis=1)
    human[:, 2] = _wrap(human[:, 2])
    past_axle[:, 2] = _wrap(past_axle[:, 2])
    ego_xy, ego_h = human[0, :2], float(human[0, 2])

    try:
        route_ids, route_line = _route(cmap, np.vstack([past_axle[-5:, :2], human[:, :2]]),
                                       np.concatenate([past_axle[-5:, 2], human[:, 2]]))  # fmt: skip
    except CommonRoadImportError:
        return None
    keep = set(cmap.lanes_within(ego_xy, crop_radius)) | set(route_ids)
    lanes = []
    for lid in sorted(keep):
        lane = cmap.lanes[lid]
        lanes.append(
            Lane(
                id=lane.id,
                centerline=lane.centerline,
                width=lane.width,
                speed_limit=lane.speed_limit,
                successors=[v for v in lane.successors if v in keep],
                predecessors=[v for v in lane.predecessors if v in keep],
                left_neighbor=lane.left_neighbor if lane.left_neighbor in keep else None,
                right_neighbor=lane.right_neighbor if lane.right_neighbor in keep else None,
                is_connector=lane.is_connector,
                intersection_id=lane.intersection_id,
                left_boundary=lane.left_boundary,
                right_boundary=lane.right_boundary,
            )
        )
    # seams between lanelets snapped and closed within the map tolerance, one polygon per connected road piece
    areas = cmap.drivable_areas(keep)
    lights = []
    for lid, light_id in sorted(cmap.light_of_lane.items()):
        if lid not in keep or light_id not in cmap.lights:
            continue
        controlled = [s for s in cmap.lanes[lid].successors if s in keep and cmap.lanes[s].is_connector] or [lid]
        light_states = _light_states(cmap.lights[light_id], t0, dt)
        stop = cmap.lanes[lid].centerline[-1]
        lights += [TrafficLight(lane_id=c, states=light_states, stop_point=stop) for c in controlled]

    agents = []
    for ob, length, width, o_times, o_states in obstacles:
        if ob is ego_ob:
            continue
        a_states, valid = _resample(o_times, o_states, future_t)
        if not valid.any():
            continue
        if np.min(np.linalg.norm(a_states[valid, :2] - ego_xy, axis=1)) > crop_radius:
            continue
        a_states[:, 2] = _wrap(a_states[:, 2])
        type_name = ob.obstacle_type.name
        static = ob.obstacle_role.name == "STATIC" if hasattr(ob, "obstacle_role") else False
        if type_name in _VEHICLE_TYPES:
            kind, subtype = "vehicle", type_name.lower()
        elif type_name in _AGENT_KIND:
            kind, subtype = _AGENT_KIND[type_name], None
        else:
            kind, subtype = "static", _STATIC_SUBTYPE.get(type_name, "generic")
        if static and kind != "static":
            a_states[:, 3] = 0.0
        agents.append(
            Agent(id=int(ob.obstacle_id), kind=kind, length=length, width=width, states=a_states, valid=valid, subtype=subtype)
        )

    speed = float(human[0, 3])
    acc, yaw_rate = _ego_rates(times, states, t0)
    t0_step = round(t0 / dt)
    return Scene(
        scene_id=f"{base}/ego{int(ego_ob.obstacle_id)}/t{t0_step}",
        lanes=lanes,
        drivable_areas=areas,
        ego=EgoState(pose=human[0, :3].copy(), speed=speed, acceleration=acc, yaw_rate=yaw_rate, past_poses=past_axle),
        agents=agents,
        route_lane_ids=route_ids,
        route_centerline=route_line,
        command=_command(route_line, ego_xy, ego_h),
        human_states=human,
        traffic_lights=lights,
        crosswalks=[],
        scene_type="commonroad",
        metadata={
            "source": str(path),
            "benchmark_id": base,
            "ego_obstacle_id": int(ego_ob.obstacle_id),
            "t0": float(t0),
            "file_dt": dt,
            "history_s": float(min(1.5, t0 - times[0])),
        },
    )


def _expand(paths_or_dir: str | os.PathLike | Sequence[str | os.PathLike]) -> tuple[list[Path], bool]:
    items = [paths_or_dir] if isinstance(paths_or_dir, (str, os.PathLike)) else list(paths_or_dir)
    files: list[Path] = []
    from_dir = False
    for item in items:
        p = Path(item)
        if p.is_dir():
            from_dir = True
            files += sorted(p.glob("*.xml"))
        elif p.exists():
            files.append(p)
        else:
            raise FileNotFoundError(f"paths_or_dir: {p} does not exist")
    if not files:
        raise CommonRoadImportError(f"paths_or_dir: no CommonRoad .xml file found in {items}")
    return files, from_dir or len(files) > 1


def load_commonroad(
    paths_or_dir: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    min_past: float = 1.5,
    future: float = 4.0,
    stride: float = 1.0,
    crop_radius: float = 200.0,
    max_queries_per_file: int | None = None,
    check_time_step: str = "raise",
    map_tolerance: float = MAP_TOLERANCE,
    heading: str = "auto",
) -> list[Scene]:
    """Load CommonRoad scenario files as NAVSIM-style queries (the choices: :mod:`rtw_drive.scenes.commonroad`).

    :param paths_or_dir: a file, a folder of ``*.xml`` files, or a list of either
    :param min_past: seconds of recorded past the ego needs at ``t0`` (NAVSIM: 1.5 s). With less, missing history
        is extrapolated at constant velocity and ``metadata["history_s"]`` says how much was recorded.
    :param future: seconds of recorded future the ego needs at ``t0`` (at least the 4 s scoring horizon)
    :param stride: seconds between consecutive ``t0`` of one ego
    :param crop_radius: lanelets and agents farther than this from the ego at ``t0`` are left out (m)
    :param max_queries_per_file: cap on the queries taken from one file (None: all)
    :param check_time_step: what to do with a file whose recorded positions and velocities disagree under its
        declared ``timeStepSize`` (median of displacement / (dt * speed) over moving vehicles outside
        [0.8, 1.25]): "raise" (:class:`CommonRoadImportError` naming the file, the time step and the ratio),
        "warn" (load it with a warning) or "ignore" (do not measure). The ratio is in ``metadata["time_step_ratio"]``.
    :param map_tolerance: metres (default 5 cm): neighbouring lanelet boundaries closer than this are snapped
        together and seams narrower than this closed, so that lane and drivable polygons join without gaps or
        slivers (:mod:`rtw_drive.scenes.commonroad.drivable`); 0 keeps the lanelets as given
    :param heading: where the headings of the ego and the obstacles come from (:mod:`rtw_drive.scenes.commonroad.headings`):
        "recorded" (the file's orientations), "motion" (the direction of travel of the smoothed recorded positions
        where the vehicle moves at more than 3 m/s, the recorded orientation below 1 m/s, blended in between) or
        "auto" (default: "motion" for a file whose recorded headings are off the direction of travel by more than
        0.25 degrees on median over its moving vehicles on nearly straight paths, "recorded" otherwise). The
        measured disagreement is in ``metadata["heading_bias_deg"]`` (signed median), ``["heading_error_deg"]`` and
        ``["heading_error_p95_deg"]`` (median and 95th percentile of its absolute value), the choice in
        ``metadata["heading_source"]``
    :return: the scenes, file by file, ego by ego, in time order
    :raises CommonRoadImportError: for a single file that is malformed, fails the time-step check or has no usable
        vehicle, or when no file of several yields a scene (each skipped file is reported with a warning)
    """
    if min_past < 0:
        raise ValueError(f"min_past must be >= 0 seconds, got {min_past}")
    if stride <= 0:
        raise ValueError(f"stride must be > 0 seconds, got {stride}")
    if crop_radius <= 0:
        raise ValueError(f"crop_radius must be > 0 metres, got {crop_radius}")
    if check_time_step not in TIME_STEP_CHECKS:
        raise ValueError(f"check_time_step must be one of {list(TIME_STEP_CHECKS)}, got {check_time_step!r}")
    map_tolerance = check_tolerance(map_tolerance)
    heading = check_heading(heading)
    files, many = _expand(paths_or_dir)
    scenes: list[Scene] = []
    errors = []
    for f in files:
        try:
            scenes += _file_queries(
                f, min_past, future, stride, crop_radius, max_queries_per_file, check_time_step, map_tolerance, heading
            )
        except CommonRoadImportError as exc:
            if not many:
                raise
            errors.append(str(exc))
            warnings.warn(f"skipping {exc}", stacklevel=2)
    if not scenes:
        raise CommonRoadImportError("no CommonRoad file yielded a scene:\n" + "\n".join(errors))
    return scenes


def make_commonroad_env(
    paths: str | os.PathLike | Sequence[str | os.PathLike], loader_kwargs: dict | None = None, **env_kwargs
) -> DrivingEnv:
    """Entry point of ``rtw_drive/CommonRoad-v0``: a :class:`~rtw_drive.env.DrivingEnv` over the queries of ``paths``.

    :param paths: CommonRoad file(s) or folder
    :param loader_kwargs: keyword arguments of :func:`load_commonroad`
    :param env_kwargs: keyword arguments of :class:`~rtw_drive.env.DrivingEnv` (obs, reward, ...)
    """
    from rtw_drive.env import DrivingEnv

    scenes = load_commonroad(paths, **(loader_kwargs or {}))
    return DrivingEnv(scenes=scenes, **env_kwargs)
