"""Builders for small hand-made scenes and plans, for tests and examples.

Every builder returns a valid :class:`rtw_drive.Scene` (world frame, docs/scoring.md conventions): lanes run in
their driving direction, agents carry 41 states ``(x, y, heading, speed)`` of their box centre at 10 Hz,
the ego pose is its rear axle, and the human trajectory defaults to driving the route at the ego's speed.

- scenes: :func:`straight_road`, :func:`intersection` (signalised, with lane connectors), :func:`add_agent`,
  :func:`set_human_from_plan`, :func:`transform_scene` (move and rotate a whole scene);
- plans (ego frame, (8, 3)): :func:`constant_velocity_plan`, :func:`constant_accel_plan`, :func:`arc_plan`,
  :func:`lane_change_plan`, :func:`route_plan`, :func:`plan_from_path`, :func:`plan_from_states`, and plans
  built to fail: :func:`collision_plan`, :func:`off_road_plan`, :func:`red_light_plan`, :func:`hard_brake_plan`;
- scoring one scene with either scorer: :func:`score_plans` / :func:`score_plan` (``"fast"`` or ``"reference"``).

>>> from rtw_drive.testing import straight_road, add_agent, constant_velocity_plan
>>> scene = straight_road(n_lanes=2, ego_speed=10.0)
>>> lead = add_agent(scene, "vehicle", x=60.0, y=0.0, heading=0.0, speed=0.0)  # a stopped car ahead
>>> plan = constant_velocity_plan(10.0)  # (8, 3), ego frame
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.scene import (
    AGENT_KINDS,
    DT,
    LIGHT_GREEN,
    LIGHT_RED,
    LIGHT_UNKNOWN,
    LIGHT_YELLOW,
    N_PAST,
    N_PLAN,
    N_STATES,
    PLAN_DT,
    PLAN_STEP,
    STATIC_SUBTYPES,
    Agent,
    DrivableArea,
    EgoState,
    Lane,
    Scene,
    TrafficLight,
)

__all__ = [
    "IMPLEMENTATIONS",
    "LIGHT_STATES",
    "add_agent",
    "agent_states",
    "arc_plan",
    "collision_plan",
    "constant_accel_plan",
    "constant_velocity_plan",
    "hard_brake_plan",
    "intersection",
    "lane_change_plan",
    "light_states",
    "off_road_plan",
    "plan_from_path",
    "plan_from_states",
    "red_light_plan",
    "route_plan",
    "score_plan",
    "score_plans",
    "set_human_from_plan",
    "states_along_polyline",
    "straight_road",
    "transform_scene",
]

#: Names accepted wherever a light state is expected.
LIGHT_STATES = {"green": LIGHT_GREEN, "yellow": LIGHT_YELLOW, "red": LIGHT_RED, "unknown": LIGHT_UNKNOWN}

_T = np.arange(N_STATES) * DT  # 0.0 ... 4.0 s
_T_PLAN = np.arange(1, N_PLAN + 1) * PLAN_DT  # 0.5 ... 4.0 s


def _wrap(a: np.ndarray | float) -> np.ndarray:
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def _distance_profile(speed: float, accel: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance travelled and speed at times ``t`` under constant acceleration, stopping (never reversing) at 0."""
    speed, accel = float(speed), float(accel)
    if accel < 0 and speed > 0:
        t_stop = speed / -accel
        tc = np.minimum(t, t_stop)
    elif accel < 0:
        tc = np.zeros_like(t)
    else:
        tc = t
    dist = speed * tc + 0.5 * accel * tc**2
    vel = np.maximum(speed + accel * tc, 0.0) if accel < 0 else speed + accel * t
    return dist, vel


# ---------------------------------------------------------------------------------------------- motion
def states_along_polyline(polyline: np.ndarray, s0: float, distances: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """Poses along a polyline: (len(distances), 4) ``x, y, heading, speed`` at arc length ``s0 + distances``.

    Beyond the ends the polyline is extended straight along its first / last segment.

    :param polyline: (N, 2) points
    :param s0: arc length of the start point
    :param distances: (T,) distances travelled from ``s0`` (non-decreasing)
    :param speeds: (T,) speeds to store
    """
    pts = np.asarray(polyline, dtype=np.float64)
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    keep = seg_len > 1e-9
    seg, seg_len = seg[keep], seg_len[keep]
    starts = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    heads = np.arctan2(seg[:, 1], seg[:, 0])
    s = s0 + np.asarray(distances, dtype=np.float64)
    idx = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(seg) - 1)
    u = (s - starts[idx]) / seg_len[idx]
    origin = pts[:-1][keep]
    xy = origin[idx] + u[:, None] * seg[idx]
    return np.column_stack([xy, heads[idx], np.asarray(speeds, dtype=np.float64)])


def agent_states(x: float, y: float, heading: float, speed: float, accel: float = 0.0, yaw_rate: float = 0.0) -> np.ndarray:
    """(41, 4) constant-acceleration / constant-yaw-rate states of a box centre (stops at speed 0, never reverses)."""
    dist, vel = _distance_profile(speed, accel, _T)
    if abs(yaw_rate) < 1e-12:
        hx = np.full(N_STATES, float(heading))
        xs = x + np.cos(heading) * dist
        ys = y + np.sin(heading) * dist
    else:
        # integrate the arc numerically at a fine step (exact enough for tests)
        fine = np.linspace(0.0, _T[-1], 4001)
        d_f, _ = _distance_profile(speed, accel, fine)
        h_f = heading + yaw_rate * fine
        ds = np.diff(d_f)
        hm = 0.5 * (h_f[1:] + h_f[:-1])
        xs_f = x + np.concatenate([[0.0], np.cumsum(ds * np.cos(hm))])
        ys_f = y + np.concatenate([[0.0], np.cumsum(ds * np.sin(hm))])
        xs, ys = np.interp(_T, fine, xs_f), np.interp(_T, fine, ys_f)
        hx = heading + yaw_rate * _T
    return np.column_stack([xs, ys, _wrap(hx), vel])


def add_agent(
    scene: Scene,
    kind: str,
    x: float,
    y: float,
    heading: float = 0.0,
    speed: float = 0.0,
    length: float | None = None,
    width: float | None = None,
    subtype: str | None = None,
    accel: float = 0.0,
    yaw_rate: float = 0.0,
    states: np.ndarray | None = None,
) -> Agent:
    """Append an agent to ``scene`` (in place) and return it.

    The box centre starts at ``(x, y)`` with ``heading`` and moves at constant acceleration (stopping at 0)
    and constant yaw rate over the 41 states, unless ``states`` (41, 4) is given.

    :param kind: "vehicle", "pedestrian", "cyclist" or "static"
    :param length: box length; default 4.5 (vehicle), 0.6 (pedestrian), 1.8 (cyclist), 0.5 (static)
    :param width: box width; default 1.9, 0.6, 0.6, 0.5
    :param subtype: for static objects "cone", "barrier", "sign" or "generic" (default "cone")
    """
    if kind not in AGENT_KINDS:
        raise ValueError(f"kind must be one of {list(AGENT_KINDS)}, got {kind!r}")
    defaults = {"vehicle": (4.5, 1.9), "pedestrian": (0.6, 0.6), "cyclist": (1.8, 0.6), "static": (0.5, 0.5)}
    d_len, d_wid = defaults[kind]
    if kind == "static":
        subtype = "cone" if subtype is None else subtype
        if subtype not in STATIC_SUBTYPES:
            raise ValueError(f"subtype must be one of {list(STATIC_SUBTYPES)} for a static object, got {subtype!r}")
        speed, accel, yaw_rate = 0.0, 0.0, 0.0
    if states is None:
        states = agent_states(x, y, heading, speed, accel, yaw_rate)
    states = np.asarray(states, dtype=np.float64)
    if states.shape != (N_STATES, 4):
        raise ValueError(f"states must have shape ({N_STATES}, 4), got {states.shape}")
    agent_id = max((a.id for a in scene.agents), default=0) + 1
    agent = Agent(
        id=agent_id,
        kind=kind,
        length=float(d_len if length is None else length),
        width=float(d_wid if width is None else width),
        states=states,
        subtype=subtype,
    )
    scene.agents.append(agent)
    return agent


# ---------------------------------------------------------------------------------------------- plans
def constant_velocity_plan(speed: float, yaw_rate: float = 0.0) -> np.ndarray:
    """(8, 3) ego-frame plan driving at ``speed`` (m/s) with a constant ``yaw_rate`` (rad/s) from the origin."""
    return constant_accel_plan(speed, 0.0, yaw_rate)


def constant_accel_plan(speed: float, accel: float, yaw_rate: float = 0.0) -> np.ndarray:
    """(8, 3) ego-frame plan from speed ``speed`` at constant ``accel`` (stopping at 0) and ``yaw_rate``."""
    s = agent_states(0.0, 0.0, 0.0, speed, accel, yaw_rate)
    return s[PLAN_STEP::PLAN_STEP, :3].copy()


def lane_change_plan(speed: float, offset: float, duration: float = 3.0, start: float = 0.0) -> np.ndarray:
    """(8, 3) ego-frame plan at constant ``speed`` that moves ``offset`` metres to the left (negative: right)
    between ``start`` and ``start + duration`` seconds along a smooth (quintic) step; heading follows the path."""
    t = _T_PLAN
    u = np.clip((t - start) / duration, 0.0, 1.0)
    y = offset * (10 * u**3 - 15 * u**4 + 6 * u**5)
    dy_du = offset * (30 * u**2 - 60 * u**3 + 30 * u**4) / duration
    x = speed * t
    heading = np.arctan2(np.where((t > start) & (t < start + duration), dy_du, 0.0), max(speed, 1e-6))
    return np.column_stack([x, y, heading])


def arc_plan(distances: np.ndarray, curvature: float = 0.0) -> np.ndarray:
    """(8, 3) ego-frame plan along a circular arc of ``curvature`` (1/m), with arc lengths ``distances`` (8,)."""
    d = np.asarray(distances, dtype=np.float64)
    if d.shape != (N_PLAN,):
        raise ValueError(f"distances must have shape ({N_PLAN},), got {d.shape}")
    if abs(curvature) < 1e-9:
        return np.column_stack([d, np.zeros_like(d), np.zeros_like(d)])
    h = curvature * d
    return np.column_stack([np.sin(h) / curvature, (1 - np.cos(h)) / curvature, _wrap(h)])


def plan_from_path(scene: Scene, path: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """(8, 3) ego-frame plan following a world-frame ``path`` (N, 2), at arc lengths ``distances`` (8,) from
    the projection of the ego rear axle onto the path."""
    pts = np.asarray(path, dtype=np.float64)
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    starts = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    ego_xy = scene.ego.pose[:2]
    best_s, best_d = 0.0, np.inf
    for i in range(len(seg)):
        if seg_len[i] < 1e-9:
            continue
        u = float(np.clip(np.dot(ego_xy - pts[i], seg[i]) / seg_len[i] ** 2, 0.0, 1.0))
        dist = float(np.linalg.norm(pts[i] + u * seg[i] - ego_xy))
        if dist < best_d:
            best_d, best_s = dist, starts[i] + u * seg_len[i]
    d = np.asarray(distances, dtype=np.float64)
    world = states_along_polyline(pts, best_s, d, np.zeros_like(d))
    return scene.world_to_ego(world[:, :3])


def plan_from_states(scene: Scene, states: np.ndarray) -> np.ndarray:
    """(8, 3) ego-frame plan from 41 world-frame rear-axle states (41, >=3): rows 5, 10, ..., 40."""
    s = np.asarray(states, dtype=np.float64)
    if s.ndim != 2 or s.shape[0] != N_STATES or s.shape[1] < 3:
        raise ValueError(f"states must have shape ({N_STATES}, >=3), got {s.shape}")
    return scene.world_to_ego(s[PLAN_STEP::PLAN_STEP, :3])


def set_human_from_plan(scene: Scene, plan: np.ndarray) -> None:
    """Replace the scene's human trajectory (in place) by a 41-state version of the ego-frame ``plan`` (8, 3).

    Positions are linearly interpolated from the ego pose at t = 0 through the 8 plan poses; headings follow
    the plan (unwrapped linear interpolation); speeds are the finite-difference speeds.
    """
    p = np.asarray(plan, dtype=np.float64)
    if p.shape != (N_PLAN, 3):
        raise ValueError(f"plan must have shape ({N_PLAN}, 3), got {p.shape}")
    world = scene.plan_to_world(np.vstack([[0.0, 0.0, 0.0], p]))
    tk = np.concatenate([[0.0], _T_PLAN])
    xs, ys = np.interp(_T, tk, world[:, 0]), np.interp(_T, tk, world[:, 1])
    hs = _wrap(np.interp(_T, tk, np.unwrap(world[:, 2])))
    v = np.hypot(np.gradient(xs, DT), np.gradient(ys, DT))
    scene.human_states = np.column_stack([xs, ys, hs, v])


# ---------------------------------------------------------------------------------------------- scenes
def _ego(pose: np.ndarray, speed: float, accel: float) -> EgoState:
    """Ego at ``pose`` with a constant-speed straight past of 1.5 s."""
    x, y, h = (float(v) for v in pose)
    back = speed * (np.arange(N_PAST)[::-1] * DT)  # 1.5 ... 0 s ago
    past = np.column_stack([x - np.cos(h) * back, y - np.sin(h) * back, np.full(N_PAST, h)])
    return EgoState(pose=np.array([x, y, h]), speed=float(speed), acceleration=float(accel), yaw_rate=0.0, past_poses=past)


def _lane(lane_id: int, centerline: np.ndarray, width: float, speed_limit: float | None, **kw) -> Lane:
    cl = np.asarray(centerline, dtype=np.float64)
    return Lane(id=lane_id, centerline=cl, width=np.full(len(cl), float(width)), speed_limit=speed_limit, **kw)


def _human_along(route: np.ndarray, ego_xy: np.ndarray, speed: float, accel: float) -> np.ndarray:
    seg = np.diff(route, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    starts = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    best_s, best_d = 0.0, np.inf
    for i in range(len(seg)):
        u = float(np.clip(np.dot(ego_xy - route[i], seg[i]) / seg_len[i] ** 2, 0.0, 1.0))
        d = float(np.linalg.norm(route[i] + u * seg[i] - ego_xy))
        if d < best_d:
            best_d, best_s = d, starts[i] + u * seg_len[i]
    dist, vel = _distance_profile(speed, accel, _T)
    return states_along_polyline(route, best_s, dist, vel)


def straight_road(
    n_lanes: int = 2,
    lane_width: float = 3.5,
    length: float = 200.0,
    speed_limit: float | None = 15.0,
    ego_lane: int = 0,
    ego_x: float = 20.0,
    ego_speed: float = 10.0,
    ego_accel: float = 0.0,
    ego_lateral: float = 0.0,
    ego_heading: float = 0.0,
    n_oncoming: int = 0,
    human_speed: float | None = None,
    human_accel: float = 0.0,
    shoulder: float = 0.0,
    scene_id: str = "test/straight_road",
) -> Scene:
    """A straight multi-lane road along +x from x = 0 to ``length``.

    Lane ``i`` (id ``i + 1``) has its centreline at ``y = i * lane_width``: lane 0 is the rightmost, higher
    indices are further left. ``n_oncoming`` extra lanes (ids ``n_lanes + 1`` ...) further left run in the
    opposite direction (-x). The drivable area is one "road" rectangle covering all lanes plus ``shoulder``
    metres either side. The route follows ``ego_lane``. The ego rear axle is at ``(ego_x, ego_lane *
    lane_width + ego_lateral)`` with heading ``ego_heading``; the human drives the route at ``human_speed``
    (default ``ego_speed``) with constant ``human_accel`` (stopping at 0).
    """
    if n_lanes < 1:
        raise ValueError(f"n_lanes must be >= 1, got {n_lanes}")
    if not 0 <= ego_lane < n_lanes:
        raise ValueError(f"ego_lane must be in [0, {n_lanes - 1}], got {ego_lane}")
    total = n_lanes + n_oncoming
    lanes = []
    for i in range(total):
        y = i * lane_width
        forward = i < n_lanes
        cl = np.array([[0.0, y], [length, y]]) if forward else np.array([[length, y], [0.0, y]])
        left = i + 2 if (forward and i + 1 < n_lanes) else None
        right = i if (forward and i > 0) else None
        if not forward:
            left = i if i > n_lanes else None  # towards the forward lanes is the oncoming lane's left
            right = i + 2 if i + 1 < total else None
        lanes.append(_lane(i + 1, cl, lane_width, speed_limit, left_neighbor=left, right_neighbor=right))
    y_lo, y_hi = -lane_width / 2 - shoulder, (total - 0.5) * lane_width + shoulder
    area = DrivableArea("road", np.array([[0.0, y_lo], [length, y_lo], [length, y_hi], [0.0, y_hi]]))
    route = lanes[ego_lane].centerline.copy()
    pose = np.array([ego_x, ego_lane * lane_width + ego_lateral, ego_heading])
    human = _human_along(route, pose[:2], ego_speed if human_speed is None else human_speed, human_accel)
    return Scene(
        scene_id=scene_id,
        lanes=lanes,
        drivable_areas=[area],
        ego=_ego(pose, ego_speed, ego_accel),
        agents=[],
        route_lane_ids=[ego_lane + 1],
        route_centerline=route,
        command="straight",
        human_states=human,
        scene_type="test_straight_road",
    )


def light_states(light: str | int | np.ndarray | list) -> np.ndarray:
    """(41,) int light states from a name ("green", "yellow", "red", "unknown"), a code, or a sequence of 41.

    A short list of names/codes such as ``["green"] * 10 + ["red"] * 31`` is accepted if it has 41 entries.
    """
    if isinstance(light, str):
        if light not in LIGHT_STATES:
            raise ValueError(f"light must be one of {list(LIGHT_STATES)}, got {light!r}")
        return np.full(N_STATES, LIGHT_STATES[light], dtype=np.int64)
    if np.isscalar(light):
        return np.full(N_STATES, int(light), dtype=np.int64)
    seq = [LIGHT_STATES[v] if isinstance(v, str) else int(v) for v in light]
    if len(seq) != N_STATES:
        raise ValueError(f"light sequence must have {N_STATES} entries, got {len(seq)}")
    return np.asarray(seq, dtype=np.int64)


def _arc(center: np.ndarray, radius: float, a0: float, a1: float, n: int = 12) -> np.ndarray:
    a = np.linspace(a0, a1, n)
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])


def intersection(
    command: str = "straight",
    light: str | int | np.ndarray | list = "green",
    lane_width: float = 3.5,
    arm_length: float = 60.0,
    speed_limit: float | None = 12.0,
    ego_dist: float = 15.0,
    ego_speed: float = 8.0,
    ego_accel: float = 0.0,
    human_speed: float | None = None,
    human_accel: float = 0.0,
    scene_id: str = "test/intersection",
) -> Scene:
    """A signalised 4-way intersection of two-way, one-lane-each-way roads (right-hand traffic).

    The intersection is the square ``[-w, w]^2`` (``w = lane_width``), typed "intersection"; each arm is a
    "road" rectangle of ``arm_length``. The ego approaches from the west heading +x in the inbound lane
    (id 1, centreline ``y = -w/2``), its rear axle ``ego_dist`` metres before the stop line at ``x = -w``.
    Lane connectors (``is_connector=True``, intersection id 1) from lane 1: id 100 straight (east, into
    lane 2), id 101 left (north, into lane 4), id 102 right (south, into lane 6). The light on each of the
    three connectors has the states ``light`` (see :func:`light_states`); its stop point is the connector's
    start. The route is lane 1, the connector for ``command``, and the exit lane. Other arms' lanes:
    ids 3 (east inbound, -x), 5 (north inbound, -y), 7 (south inbound, +y) and 8 (west outbound, -x).
    """
    connector_for = {"straight": 100, "left": 101, "right": 102}
    if command not in connector_for:
        raise ValueError(f"command must be one of {list(connector_for)}, got {command!r}")
    w, L = float(lane_width), float(arm_length)
    h = w / 2
    lanes = [
        _lane(1, [[-w - L, -h], [-w, -h]], w, speed_limit, successors=[100, 101, 102], left_neighbor=None),
        _lane(2, [[w, -h], [w + L, -h]], w, speed_limit, predecessors=[100]),
        _lane(3, [[w + L, h], [w, h]], w, speed_limit),
        _lane(4, [[h, w], [h, w + L]], w, speed_limit, predecessors=[101]),
        _lane(5, [[-h, w + L], [-h, w]], w, speed_limit),
        _lane(6, [[-h, -w], [-h, -w - L]], w, speed_limit, predecessors=[102]),
        _lane(7, [[h, -w - L], [h, -w]], w, speed_limit),
        _lane(8, [[-w, h], [-w - L, h]], w, speed_limit),
    ]
    # straight: along y = -h; left: arc about (-w, w) radius 1.5 w from heading 0 to pi/2; right: about (-w, -w)
    straight = np.array([[-w, -h], [w, -h]])
    left = _arc(np.array([-w, w]), 1.5 * w, -np.pi / 2, 0.0)
    right = _arc(np.array([-w, -w]), h, np.pi / 2, 0.0)
    conn_kw = {"is_connector": True, "intersection_id": 1, "predecessors": [1]}
    lanes += [
        _lane(100, straight, w, speed_limit, successors=[2], **conn_kw),
        _lane(101, left, w, speed_limit, successors=[4], **conn_kw),
        _lane(102, right, w, speed_limit, successors=[6], **conn_kw),
    ]
    states = light_states(light)
    lights = [TrafficLight(lane_id=i, states=states.copy(), stop_point=np.array([-w, -h])) for i in (100, 101, 102)]
    areas = [
        DrivableArea("intersection", np.array([[-w, -w], [w, -w], [w, w], [-w, w]])),
        DrivableArea("road", np.array([[-w - L, -w], [-w, -w], [-w, w], [-w - L, w]])),
        DrivableArea("road", np.array([[w, -w], [w + L, -w], [w + L, w], [w, w]])),
        DrivableArea("road", np.array([[-w, w], [w, w], [w, w + L], [-w, w + L]])),
        DrivableArea("road", np.array([[-w, -w - L], [w, -w - L], [w, -w], [-w, -w]])),
    ]
    by_id = {lane.id: lane for lane in lanes}
    conn = connector_for[command]
    exit_lane = by_id[conn].successors[0]
    route = np.vstack([by_id[1].centerline, by_id[conn].centerline[1:], by_id[exit_lane].centerline[1:]])
    pose = np.array([-w - ego_dist, -h, 0.0])
    human = _human_along(route, pose[:2], ego_speed if human_speed is None else human_speed, human_accel)
    return Scene(
        scene_id=scene_id,
        lanes=lanes,
        drivable_areas=areas,
        ego=_ego(pose, ego_speed, ego_accel),
        agents=[],
        route_lane_ids=[1, conn, exit_lane],
        route_centerline=route,
        command=command,
        human_states=human,
        traffic_lights=lights,
        scene_type="test_intersection",
    )


# ---------------------------------------------------------------------------------------------- transforms
def transform_scene(scene: Scene, dx: float = 0.0, dy: float = 0.0, dtheta: float = 0.0) -> Scene:
    """A copy of ``scene`` with every world-frame quantity rotated by ``dtheta`` about the origin, then
    shifted by ``(dx, dy)``. Ego-frame plans mean the same motion in both scenes."""
    c, s = np.cos(dtheta), np.sin(dtheta)
    rot = np.array([[c, -s], [s, c]])

    def pts(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        a = np.asarray(a, dtype=np.float64)
        return a @ rot.T + np.array([dx, dy])

    def poses(a: np.ndarray) -> np.ndarray:
        a = np.array(a, dtype=np.float64, copy=True)
        a[..., :2] = pts(a[..., :2])
        a[..., 2] = _wrap(a[..., 2] + dtheta)
        return a

    d = scene.to_dict()
    out = Scene.from_dict(d)
    for lane in out.lanes:
        lane.centerline = pts(lane.centerline)
        lane.left_boundary = pts(lane.left_boundary)
        lane.right_boundary = pts(lane.right_boundary)
    for area in out.drivable_areas:
        area.exterior = pts(area.exterior)
        area.holes = [pts(hole) for hole in area.holes]
    for light in out.traffic_lights:
        light.stop_point = pts(light.stop_point)
    for agent in out.agents:
        agent.states = poses(agent.states)
    out.crosswalks = [pts(c) for c in out.crosswalks]
    out.route_centerline = pts(out.route_centerline)
    out.human_states = poses(out.human_states)
    out.ego.pose = poses(out.ego.pose)
    out.ego.past_poses = poses(out.ego.past_poses)
    return out


# ---------------------------------------------------------------------------------------------- scoring
#: The two scorers that tests run side by side.
IMPLEMENTATIONS = ("fast", "reference")


def score_plans(scene: Scene, plans: np.ndarray, implementation: str = "fast") -> list[dict[str, float]]:
    """Score plans (G, 8, 3) (or one plan (8, 3)) of one scene with the fast scorer (:func:`rtw_drive.score`)
    or the reference (:func:`rtw_drive.scoring.reference.reference_score_batch`): one flat dict of floats per plan."""
    p = np.asarray(plans, dtype=np.float64)
    if p.ndim == 2:
        p = p[None]
    if implementation == "fast":
        from rtw_drive.scoring import score

        res = score([scene], p[None])
        return [{k: float(np.asarray(v)[0, g]) for k, v in res.items()} for g in range(len(p))]
    if implementation == "reference":
        from rtw_drive.scoring.reference import reference_score_batch

        return reference_score_batch(scene, p)
    raise ValueError(f"implementation must be one of {list(IMPLEMENTATIONS)}, got {implementation!r}")


def score_plan(scene: Scene, plan: np.ndarray, implementation: str = "fast") -> dict[str, float]:
    """:func:`score_plans` for one plan (8, 3)."""
    return score_plans(scene, np.asarray(plan)[None], implementation)[0]


# ---------------------------------------------------------------------------------------------- adversarial plans
def collision_plan(scene: Scene, agent_index: int, step: int = 25) -> np.ndarray:
    """(8, 3) ego-frame plan that drives straight at ``scene.agents[agent_index]``'s box centre at ``step``,
    arriving with its front bumper there at that time (constant speed, then on along the same line)."""
    from rtw_drive.scenes.vehicle import EGO_FRONT

    target = scene.world_to_ego(np.asarray(scene.agents[agent_index].states[step, :2]))
    dist = float(np.hypot(*target))
    heading = float(np.arctan2(target[1], target[0]))
    speed = max(dist - EGO_FRONT, 0.0) / (step * DT)
    d = speed * _T_PLAN
    return np.column_stack([d * np.cos(heading), d * np.sin(heading), np.full(N_PLAN, heading)])


def off_road_plan(scene: Scene, offset: float = 12.0, duration: float = 2.5) -> np.ndarray:
    """(8, 3) plan that swerves ``offset`` metres sideways (left positive) at the ego's speed (at least 5 m/s)."""
    return lane_change_plan(max(float(scene.ego.speed), 5.0), offset, duration)


def route_plan(scene: Scene, speed: float, accel: float = 0.0) -> np.ndarray:
    """(8, 3) plan along the route centreline from the ego's projection, at constant ``accel`` from ``speed``."""
    dist, _ = _distance_profile(speed, accel, _T_PLAN)
    return plan_from_path(scene, scene.route_centerline, dist)


def red_light_plan(scene: Scene) -> np.ndarray | None:
    """(8, 3) plan along the route fast enough to enter the first on-route connector that is red at some
    step, or None if the scene has none."""
    by_id = scene.lane_by_id
    route_ids = set(scene.route_lane_ids)
    for light in scene.traffic_lights:
        lane = by_id.get(light.lane_id)
        if lane is None or lane.id not in route_ids or not np.any(np.asarray(light.states) == LIGHT_RED):
            continue
        entry = scene.world_to_ego(np.asarray(lane.centerline[0]))
        red_steps = np.flatnonzero(np.asarray(light.states) == LIGHT_RED)
        t_red = max(float(red_steps[-1]) * DT, 1.0)
        # reach the connector entry (front bumper past it by 2 m) by the last red step
        need = max(float(np.hypot(*entry)) + 2.0, 1.0)
        return route_plan(scene, max(need / t_red, float(scene.ego.speed)))
    return None


def hard_brake_plan(scene: Scene, decel: float = 8.0) -> np.ndarray:
    """(8, 3) plan braking at ``decel`` m/s^2 from the ego's speed along the route (uncomfortable)."""
    return route_plan(scene, float(scene.ego.speed), -abs(decel))
