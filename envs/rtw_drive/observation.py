"""Observations a planner may use: a fixed-size vector and a bird's-eye-view raster.

Both are computed **only from what a planner knows at t = 0**: the map, the route and the command,
the ego's current state and its past 1.5 s, and every agent's *current* box, heading and speed
(``agent.states[0]``, ``agent.valid[0]``), traffic-light states at t = 0. Nothing is read from an
agent's future (``states[1:]``), the human trajectory (``scene.human_states``) or a light's future
states; the tests perturb exactly those and check that the observation does not move.

All positions are in the ego's rear-axle frame at t = 0 (x forward, y left, heading counter-clockwise).

Vector observation (``obs="vector"``, float32 of length :data:`OBS_DIM`). Each entry is a physical
quantity divided by a scale so that typical values are of order 1: ``obs * OBS_SCALE`` gives SI units
(metres, m/s, m/s^2, rad, rad/s); entries are clipped to ``[-OBS_BOUND, OBS_BOUND]``.
:data:`OBS_LAYOUT` maps each slice name to its ``slice``, and
:data:`OBS_NAMES` names every index. Slices, in order:

==================  =====  =========================================================================
name                size   content (unit / scale)
==================  =====  =========================================================================
``ego_dynamics``    3      speed (m/s / 10), longitudinal acceleration (m/s^2 / 1), yaw rate (rad/s / 1)
``ego_past``        15     rear-axle poses at -1.5, -1.2, -0.9, -0.6, -0.3 s: (x, y) (m / 10), heading (rad)
``command``         3      one-hot: left, straight, right
``route``           40     route centreline points at :data:`ROUTE_S` metres of arc length ahead of the
                           ego's projection on the route, (x, y) (m / 10); linear extrapolation beyond its end
``speed_limit``     2      speed limit of the ego's route lane (m/s / 10; 15 m/s when unknown), known flag
``lane``            9      signed lateral offset from the nearest same-direction lane centreline (m, left +),
                           heading error to it (rad), its width (m / 4), has left neighbour, has right
                           neighbour, on a lane connector / in an intersection, free drivable distance
                           to the left, to the right and ahead along the ego axes (m / 10, capped at
                           :data:`EDGE_RANGE`)
``light``           6      the first traffic light on the route ahead: distance along the route to its
                           stop line (m / 10, capped at :data:`LIGHT_RANGE`), state one-hot green,
                           yellow, red, unknown, and "no light" flag
``agents``          104    the :data:`K_AGENTS` nearest agents present at t = 0 within
                           :data:`AGENT_RANGE`, nearest first, 13 features each: x, y (m / 10),
                           cos and sin of relative heading, velocity vx, vy (m/s / 10), length, width
                           (m / 5), kind one-hot (vehicle, pedestrian, cyclist, static), present flag;
                           absent slots are all zeros
==================  =====  =========================================================================

BEV raster (``obs="bev"``, uint8 of shape ``(BEV_CHANNELS, BEV_SIZE, BEV_SIZE)``, channels first for
SB3's ``CnnPolicy``): ego-centred, x forward pointing up the image, y left pointing left,
:data:`BEV_RESOLUTION` metres per pixel, the ego's rear axle :data:`BEV_BEHIND` metres above the
bottom edge. Channels (:data:`BEV_CHANNEL_NAMES`): drivable area; lane boundaries (255), lane
centrelines (128) and crosswalks (64); route centreline; vehicles and cyclists at t = 0; pedestrians
and static objects at t = 0; agent speed (box filled with ``min(speed / 20 m/s, 1) * 255``); ego box
(255) and its past 1.5 s rear-axle path (128); lane connectors with a light, by state at t = 0
(red 255, yellow 170, green 85, unknown 40).

Observations are deterministic functions of the scene; :class:`ObservationCache` memoises them per
scene object so that a batch of queries over repeated scenes costs one computation per scene.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely

from rtw_drive.scenes.scene import AGENT_KINDS, COMMANDS, Scene
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH

K_AGENTS = 8  #: agents in the vector observation
AGENT_RANGE = 80.0  #: m, agents further away are left out
AGENT_FEATURES = 13
#: arc lengths (m) ahead of the ego's projection at which the route is sampled
ROUTE_S = np.array([0, 2, 4, 6, 8, 10, 13, 16, 20, 25, 30, 36, 43, 50, 60, 70, 85, 100, 115, 130], dtype=np.float64)
PAST_INDICES = (0, 3, 6, 9, 12)  #: rows of ``ego.past_poses`` used (-1.5, -1.2, -0.9, -0.6, -0.3 s)
EDGE_RANGE = 30.0  #: m, range of the free-space rays
EDGE_STEP = 0.25  #: m, sampling step of the free-space rays
LIGHT_RANGE = 100.0  #: m, lights further along the route count as "no light"
DEFAULT_SPEED_LIMIT = 15.0  #: m/s, docs/scoring.md section 4
OBS_BOUND = 100.0  #: every (scaled) vector entry is clipped to [-OBS_BOUND, OBS_BOUND]
POS_SCALE = 10.0
SPEED_SCALE = 10.0
SIZE_SCALE = 5.0

_SLICES: list[tuple[str, int]] = [
    ("ego_dynamics", 3),
    ("ego_past", 3 * len(PAST_INDICES)),
    ("command", len(COMMANDS)),
    ("route", 2 * len(ROUTE_S)),
    ("speed_limit", 2),
    ("lane", 9),
    ("light", 6),
    ("agents", K_AGENTS * AGENT_FEATURES),
]


def _build_layout() -> tuple[dict[str, slice], int]:
    layout, start = {}, 0
    for name, size in _SLICES:
        layout[name] = slice(start, start + size)
        start += size
    return layout, start


OBS_LAYOUT, OBS_DIM = _build_layout()
"""``OBS_LAYOUT[name]`` is the slice of the vector observation holding ``name``; ``OBS_DIM`` its length."""


def _build_names_and_scale() -> tuple[list[str], np.ndarray]:
    names: list[str] = []
    scale: list[float] = []

    def add(name: str, s: float) -> None:
        names.append(name)
        scale.append(s)

    add("ego_speed", SPEED_SCALE)
    add("ego_accel", 1.0)
    add("ego_yaw_rate", 1.0)
    for i in PAST_INDICES:
        t = -1.5 + 0.1 * i
        add(f"ego_past_{t:+.1f}s_x", POS_SCALE)
        add(f"ego_past_{t:+.1f}s_y", POS_SCALE)
        add(f"ego_past_{t:+.1f}s_heading", 1.0)
    for c in COMMANDS:
        add(f"command_{c}", 1.0)
    for s in ROUTE_S:
        add(f"route_{int(s)}m_x", POS_SCALE)
        add(f"route_{int(s)}m_y", POS_SCALE)
    add("speed_limit", SPEED_SCALE)
    add("speed_limit_known", 1.0)
    for name, s in (
        ("lane_lateral_offset", 1.0),
        ("lane_heading_error", 1.0),
        ("lane_width", 4.0),
        ("lane_has_left", 1.0),
        ("lane_has_right", 1.0),
        ("lane_in_intersection", 1.0),
        ("edge_left", POS_SCALE),
        ("edge_right", POS_SCALE),
        ("edge_ahead", POS_SCALE),
    ):
        add(name, s)
    add("light_distance", POS_SCALE)
    for st in ("green", "yellow", "red", "unknown", "none"):
        add(f"light_{st}", 1.0)
    for k in range(K_AGENTS):
        for name, s in (
            ("x", POS_SCALE),
            ("y", POS_SCALE),
            ("cos_heading", 1.0),
            ("sin_heading", 1.0),
            ("vx", SPEED_SCALE),
            ("vy", SPEED_SCALE),
            ("length", SIZE_SCALE),
            ("width", SIZE_SCALE),
            *[(f"kind_{kind}", 1.0) for kind in AGENT_KINDS],
            ("present", 1.0),
        ):
            add(f"agent{k}_{name}", s)
    return names, np.asarray(scale, dtype=np.float32)


OBS_NAMES, OBS_SCALE = _build_names_and_scale()
"""Name of every vector index, and the scale that turns an entry back into SI units (``obs * OBS_SCALE``)."""
assert len(OBS_NAMES) == OBS_DIM == 182

# ---------------------------------------------------------------------------------------------- BEV
BEV_SIZE = 96  #: pixels (height = width)
BEV_RESOLUTION = 0.75  #: metres per pixel
BEV_BEHIND = 18.0  #: metres from the ego's rear axle to the bottom edge of the raster
BEV_CHANNEL_NAMES = (
    "drivable_area",
    "lanes",
    "route",
    "vehicles",
    "pedestrians_static",
    "agent_speed",
    "ego",
    "traffic_lights",
)
BEV_CHANNELS = len(BEV_CHANNEL_NAMES)
_LIGHT_VALUE = np.array([85, 170, 255, 40], dtype=np.uint8)  # green, yellow, red, unknown


# ------------------------------------------------------------------------------------ polyline helpers
def _wrap(a: np.ndarray | float) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _arclength(poly: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def project_on_polyline(poly: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Project points onto a polyline.

    :param poly: (N, 2) polyline, N >= 2
    :param points: (M, 2) points
    :return: arc length of the projection (M,), signed lateral offset (left of the direction of travel
        is positive) (M,), unsigned distance (M,), and the heading of the segment projected on (M,)
    """
    poly = np.asarray(poly, dtype=np.float64)
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    a, d = poly[:-1], np.diff(poly, axis=0)
    seg_len2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    rel = pts[:, None, :] - a[None]  # (M, S, 2)
    t = np.clip(np.einsum("msk,sk->ms", rel, d) / seg_len2, 0.0, 1.0)
    closest = a[None] + t[..., None] * d[None]
    dist2 = np.sum((pts[:, None, :] - closest) ** 2, axis=-1)
    j = np.argmin(dist2, axis=1)
    rows = np.arange(len(pts))
    cum = _arclength(poly)
    s = cum[j] + t[rows, j] * np.sqrt(seg_len2[j])
    dj = d[j]
    cross = dj[:, 0] * rel[rows, j, 1] - dj[:, 1] * rel[rows, j, 0]
    dist = np.sqrt(dist2[rows, j])
    lateral = np.where(cross >= 0, dist, -dist)
    heading = np.arctan2(dj[:, 1], dj[:, 0])
    return s, lateral, dist, heading


def interpolate_polyline(poly: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s`` along a polyline, extrapolated linearly beyond both ends: (len(s), 2)."""
    poly = np.asarray(poly, dtype=np.float64)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(poly, axis=0), axis=1) > 1e-9])
    if keep.sum() >= 2:
        poly = poly[keep]  # repeated vertices would give zero-length end segments (no direction)
    cum = _arclength(poly)
    s = np.asarray(s, dtype=np.float64)
    out = np.stack([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])], axis=-1)
    for mask, p0, p1, s_ref in ((s > cum[-1], poly[-2], poly[-1], cum[-1]), (s < 0.0, poly[1], poly[0], 0.0)):
        if np.any(mask):
            direction = p1 - p0
            direction = direction / max(float(np.linalg.norm(direction)), 1e-9)
            out[mask] = p1 + np.abs(s[mask] - s_ref)[:, None] * direction
    return out


def lane_boundaries(lane: Any) -> tuple[np.ndarray, np.ndarray]:
    """Left and right boundary polylines of a lane (given, or centreline +- width / 2)."""
    if lane.left_boundary is not None and lane.right_boundary is not None:
        return np.asarray(lane.left_boundary), np.asarray(lane.right_boundary)
    c = np.asarray(lane.centerline, dtype=np.float64)
    d = np.gradient(c, axis=0)
    n = np.stack([-d[:, 1], d[:, 0]], axis=-1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    half = 0.5 * np.asarray(lane.width, dtype=np.float64)[:, None]
    return c + half * n, c - half * n


def _drivable_polygons(scene: Scene) -> list[shapely.Polygon]:
    polys = []
    for area in scene.drivable_areas:
        p = shapely.Polygon(area.exterior, holes=[h for h in area.holes])
        if not p.is_valid:
            p = shapely.make_valid(p)
        shapely.prepare(p)
        polys.append(p)
    return polys


def _inside_any(polys: list[shapely.Geometry], xy: np.ndarray) -> np.ndarray:
    inside = np.zeros(len(xy), dtype=bool)
    if len(xy) == 0:
        return inside
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    for p in polys:
        x0, y0, x1, y1 = p.bounds
        if x1 < lo[0] or x0 > hi[0] or y1 < lo[1] or y0 > hi[1]:
            continue
        inside |= shapely.intersects_xy(p, xy[:, 0], xy[:, 1])
    return inside


def _free_distance(polys: list[shapely.Geometry], origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance along each unit direction from origin to the first point outside every drivable polygon."""
    steps = np.arange(1, int(EDGE_RANGE / EDGE_STEP) + 1) * EDGE_STEP  # (R,)
    pts = origin[None, None, :] + steps[None, :, None] * directions[:, None, :]  # (D, R, 2)
    inside = _inside_any(polys, pts.reshape(-1, 2)).reshape(pts.shape[:2])
    if not _inside_any(polys, origin[None])[0]:
        return np.zeros(len(directions))
    first_out = np.where(~inside.all(axis=1), np.argmin(inside, axis=1), len(steps))
    return np.concatenate([[0.0], steps])[first_out]


# ------------------------------------------------------------------------------------------- vector
def _lane_segments(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All lane centreline segments: starts (S, 2), deltas (S, 2), owning lane index (S,), segment widths (S,)."""
    starts, deltas, owner, widths = [], [], [], []
    for i, lane in enumerate(scene.lanes):
        c = np.asarray(lane.centerline, dtype=np.float64)
        w = np.asarray(lane.width, dtype=np.float64)
        starts.append(c[:-1])
        deltas.append(np.diff(c, axis=0))
        owner.append(np.full(len(c) - 1, i))
        widths.append(0.5 * (w[:-1] + w[1:]))
    return np.concatenate(starts), np.concatenate(deltas), np.concatenate(owner), np.concatenate(widths)


def _nearest_lanes(scene: Scene, ego_xy: np.ndarray, ego_heading: float) -> tuple[Any | None, tuple | None]:
    """The route lane nearest to the ego, and (lane, lateral offset, heading error, width) of the nearest lane
    segment running in the ego's direction (any direction if none does)."""
    if not scene.lanes:
        return None, None
    a, d, owner, widths = _lane_segments(scene)
    len2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    rel = ego_xy[None] - a
    t = np.clip(np.einsum("ij,ij->i", rel, d) / len2, 0.0, 1.0)
    off = rel - t[:, None] * d
    dist = np.hypot(off[:, 0], off[:, 1])
    head = np.arctan2(d[:, 1], d[:, 0])
    err = _wrap(ego_heading - head)
    on_route = np.isin([lane.id for lane in scene.lanes], list(scene.route_lane_ids))[owner]
    route_lane = scene.lanes[int(owner[np.argmin(np.where(on_route, dist, np.inf))])] if on_route.any() else None
    j = int(np.argmin(dist + 1e6 * (np.abs(err) > np.pi / 2)))
    cross = d[j, 0] * rel[j, 1] - d[j, 1] * rel[j, 0]
    lateral = float(dist[j] if cross >= 0 else -dist[j])
    return route_lane, (scene.lanes[int(owner[j])], lateral, float(err[j]), float(widths[j]))


def vector_observation(scene: Scene) -> np.ndarray:
    """The vector observation of one scene (float32, shape ``(OBS_DIM,)``); see the module docstring."""
    obs = np.zeros(OBS_DIM, dtype=np.float64)
    ego = scene.ego
    x0, y0, h0 = (float(v) for v in ego.pose)
    ego_xy = np.array([x0, y0])
    c0, s0 = np.cos(h0), np.sin(h0)

    # ego dynamics and past
    obs[OBS_LAYOUT["ego_dynamics"]] = (ego.speed, ego.acceleration, ego.yaw_rate)
    past = scene.world_to_ego(np.asarray(ego.past_poses)[list(PAST_INDICES)])
    obs[OBS_LAYOUT["ego_past"]] = past.reshape(-1)
    obs[OBS_LAYOUT["command"]][COMMANDS.index(scene.command)] = 1.0

    # route samples ahead
    route = np.asarray(scene.route_centerline, dtype=np.float64)
    s_ego, _, _, _ = project_on_polyline(route, ego_xy[None])
    route_pts = interpolate_polyline(route, s_ego[0] + ROUTE_S)
    obs[OBS_LAYOUT["route"]] = scene.world_to_ego(route_pts).reshape(-1)

    # speed limit of the route lane the ego is on
    route_lane, nearest = _nearest_lanes(scene, ego_xy, h0)
    limit = None if route_lane is None else route_lane.speed_limit
    obs[OBS_LAYOUT["speed_limit"]] = (DEFAULT_SPEED_LIMIT if limit is None else limit, float(limit is not None))

    # nearest same-direction lane, neighbours, free space
    lane_feat = np.zeros(9)
    if nearest is not None:
        lane, lat, err, width = nearest
        lane_feat[:6] = (lat, err, width, lane.left_neighbor is not None, lane.right_neighbor is not None, lane.is_connector)
    polys = _drivable_polygons(scene)
    in_intersection = any(
        a.kind == "intersection" and p.contains(shapely.Point(ego_xy))
        for a, p in zip(scene.drivable_areas, polys, strict=True)
    )
    lane_feat[5] = max(lane_feat[5], float(in_intersection))
    dirs = np.array([[-s0, c0], [s0, -c0], [c0, s0]])  # left, right, ahead
    lane_feat[6:9] = _free_distance(polys, ego_xy, dirs)
    obs[OBS_LAYOUT["lane"]] = lane_feat

    # first traffic light on the route ahead
    light_feat = np.zeros(6)
    light_feat[0], light_feat[5] = LIGHT_RANGE, 1.0
    on_route = set(scene.route_lane_ids)
    lanes_by_id = scene.lane_by_id if scene.traffic_lights else {}
    route_lights = [tl for tl in scene.traffic_lights if tl.lane_id in on_route and tl.lane_id in lanes_by_id]
    if route_lights:
        stops = np.array(
            [
                tl.stop_point if tl.stop_point is not None else np.asarray(lanes_by_id[tl.lane_id].centerline)[0]
                for tl in route_lights
            ],
            dtype=np.float64,
        )
        ds = project_on_polyline(route, stops)[0] - s_ego[0]
        # a stop line up to 2 m behind the rear axle still governs the ego (its front is past it)
        ahead = (ds >= -2.0) & (ds < LIGHT_RANGE)
        if ahead.any():
            k = int(np.argmin(np.where(ahead, ds, np.inf)))
            light_feat[:] = 0.0
            light_feat[0] = max(float(ds[k]), 0.0)
            light_feat[1 + int(route_lights[k].states[0])] = 1.0
    obs[OBS_LAYOUT["light"]] = light_feat

    # K nearest agents present at t = 0
    agents = [a for a in scene.agents if bool(np.asarray(a.valid)[0])]
    if agents:
        st = np.array([np.asarray(a.states)[0] for a in agents], dtype=np.float64)  # (A, 4) at t = 0 only
        ego_centre = ego_xy + 0.5 * (EGO_FRONT - EGO_REAR) * np.array([c0, s0])
        dist = np.linalg.norm(st[:, :2] - ego_centre, axis=1)
        order = [i for i in np.argsort(dist, kind="stable") if dist[i] <= AGENT_RANGE][:K_AGENTS]
        feat = np.zeros((K_AGENTS, AGENT_FEATURES))
        if order:
            sel = st[order]
            rel = scene.world_to_ego(sel[:, :3])
            dh = rel[:, 2]
            vel_world = sel[:, 3:4] * np.stack([np.cos(sel[:, 2]), np.sin(sel[:, 2])], axis=-1)
            vx = c0 * vel_world[:, 0] + s0 * vel_world[:, 1]
            vy = -s0 * vel_world[:, 0] + c0 * vel_world[:, 1]
            n = len(order)
            feat[:n, 0], feat[:n, 1] = rel[:, 0], rel[:, 1]
            feat[:n, 2], feat[:n, 3] = np.cos(dh), np.sin(dh)
            feat[:n, 4], feat[:n, 5] = vx, vy
            feat[:n, 6] = [agents[i].length for i in order]
            feat[:n, 7] = [agents[i].width for i in order]
            for row, i in enumerate(order):
                feat[row, 8 + AGENT_KINDS.index(agents[i].kind)] = 1.0
            feat[:n, 12] = 1.0
        obs[OBS_LAYOUT["agents"]] = feat.reshape(-1)
    return np.clip(obs / OBS_SCALE, -OBS_BOUND, OBS_BOUND).astype(np.float32)


# ---------------------------------------------------------------------------------------------- BEV
def _pixel_grid() -> np.ndarray:
    """Ego-frame (x, y) of every pixel centre, (BEV_SIZE, BEV_SIZE, 2); row 0 is the far front."""
    idx = np.arange(BEV_SIZE) + 0.5
    x = (BEV_SIZE - idx) * BEV_RESOLUTION - BEV_BEHIND  # rows: top = far ahead
    y = (BEV_SIZE / 2 - idx) * BEV_RESOLUTION  # cols: left = +y
    return np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)


_GRID = _pixel_grid()


def _to_pixels(xy_ego: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    row = np.floor(BEV_SIZE - (xy_ego[..., 0] + BEV_BEHIND) / BEV_RESOLUTION).astype(np.int64)
    col = np.floor(BEV_SIZE / 2 - xy_ego[..., 1] / BEV_RESOLUTION).astype(np.int64)
    return row, col


def _draw_polyline(img: np.ndarray, poly_ego: np.ndarray, value: int, thickness: int = 0) -> None:
    poly_ego = np.asarray(poly_ego, dtype=np.float64)
    if len(poly_ego) < 2:
        return
    cum = _arclength(poly_ego)
    if cum[-1] <= 0:
        return
    s = np.arange(0.0, cum[-1] + 1e-9, 0.4 * BEV_RESOLUTION)
    pts = np.stack([np.interp(s, cum, poly_ego[:, 0]), np.interp(s, cum, poly_ego[:, 1])], axis=-1)
    row, col = _to_pixels(pts)
    for dr in range(-thickness, thickness + 1):
        for dc in range(-thickness, thickness + 1):
            r, c = row + dr, col + dc
            ok = (r >= 0) & (r < BEV_SIZE) & (c >= 0) & (c < BEV_SIZE)
            img[r[ok], c[ok]] = np.maximum(img[r[ok], c[ok]], value)


def _fill_boxes(img: np.ndarray, boxes: np.ndarray, values: np.ndarray) -> None:
    """Fill oriented boxes (B, 5) = x, y, heading, length, width (ego frame) with per-box values."""
    if len(boxes) == 0:
        return
    g = _GRID.reshape(-1, 2)
    dx = g[None, :, 0] - boxes[:, None, 0]
    dy = g[None, :, 1] - boxes[:, None, 1]
    c, s = np.cos(boxes[:, 2])[:, None], np.sin(boxes[:, 2])[:, None]
    lon, lat = c * dx + s * dy, -s * dx + c * dy
    # at least one pixel wide so that pedestrians and cones stay visible
    half_l = np.maximum(boxes[:, 3:4] / 2, BEV_RESOLUTION / 2)
    half_w = np.maximum(boxes[:, 4:5] / 2, BEV_RESOLUTION / 2)
    inside = (np.abs(lon) <= half_l) & (np.abs(lat) <= half_w)  # (B, P)
    val = np.where(inside, np.asarray(values, dtype=np.uint8)[:, None], 0).max(axis=0)
    flat = img.reshape(-1)
    np.maximum(flat, val.astype(np.uint8), out=flat)


def bev_observation(scene: Scene) -> np.ndarray:
    """The BEV raster of one scene: uint8 ``(BEV_CHANNELS, BEV_SIZE, BEV_SIZE)``; see the module docstring."""
    img = np.zeros((BEV_CHANNELS, BEV_SIZE, BEV_SIZE), dtype=np.uint8)
    world_grid = scene.plan_to_world(_GRID.reshape(-1, 2))
    polys = _drivable_polygons(scene)
    img[0] = np.where(_inside_any(polys, world_grid), 255, 0).reshape(BEV_SIZE, BEV_SIZE).astype(np.uint8)

    half_diag = BEV_SIZE * BEV_RESOLUTION
    ego_xy = np.asarray(scene.ego.pose[:2], dtype=np.float64)

    def near(poly: np.ndarray) -> bool:
        return bool(np.min(np.linalg.norm(np.asarray(poly)[:, :2] - ego_xy, axis=1)) < half_diag + 50.0)

    light_of = {tl.lane_id: int(tl.states[0]) for tl in scene.traffic_lights}
    for lane in scene.lanes:
        if not near(lane.centerline):
            continue
        left, right = lane_boundaries(lane)
        _draw_polyline(img[1], scene.world_to_ego(left), 255)
        _draw_polyline(img[1], scene.world_to_ego(right), 255)
        centre = scene.world_to_ego(np.asarray(lane.centerline))
        _draw_polyline(img[1], centre, 128)
        if lane.id in light_of:
            _draw_polyline(img[7], centre, int(_LIGHT_VALUE[light_of[lane.id]]), thickness=1)
    if scene.crosswalks:
        cw_mask = _inside_any([shapely.Polygon(c) for c in scene.crosswalks], world_grid).reshape(BEV_SIZE, BEV_SIZE)
        img[1][cw_mask] = np.maximum(img[1][cw_mask], 64)
    _draw_polyline(img[2], scene.world_to_ego(np.asarray(scene.route_centerline)), 255, thickness=1)

    agents = [a for a in scene.agents if bool(np.asarray(a.valid)[0])]
    if agents:
        st = np.array([np.asarray(a.states)[0] for a in agents], dtype=np.float64)
        rel = scene.world_to_ego(st[:, :3])
        boxes = np.column_stack([rel, [a.length for a in agents], [a.width for a in agents]])
        vehicle = np.array([a.kind in ("vehicle", "cyclist") for a in agents])
        _fill_boxes(img[3], boxes[vehicle], np.full(int(vehicle.sum()), 255))
        _fill_boxes(img[4], boxes[~vehicle], np.full(int((~vehicle).sum()), 255))
        _fill_boxes(img[5], boxes, np.clip(st[:, 3] / 20.0, 0.0, 1.0) * 255)

    past = scene.world_to_ego(np.asarray(scene.ego.past_poses))
    _draw_polyline(img[6], past[:, :2], 128)
    ego_box = np.array([[0.5 * (EGO_FRONT - EGO_REAR), 0.0, 0.0, EGO_FRONT + EGO_REAR, EGO_WIDTH]])
    _fill_boxes(img[6], ego_box, np.array([255]))
    return img


# --------------------------------------------------------------------------------------- caching
OBS_KINDS = ("vector", "bev", "dict")


class ObservationCache:
    """Memoises observations per scene object (observations are deterministic functions of the scene).

    :param obs: "vector", "bev" or "dict" (both, as ``{"vector": ..., "bev": ...}``)
    :param max_size: entries kept (least recently inserted dropped first); None keeps all
    """

    def __init__(self, obs: str = "vector", max_size: int | None = None) -> None:
        if obs not in OBS_KINDS:
            raise ValueError(f"obs must be one of {list(OBS_KINDS)}, got {obs!r}")
        self.obs = obs
        self.max_size = max_size
        self._cache: dict[int, tuple[Scene, Any]] = {}

    def __call__(self, scene: Scene) -> np.ndarray | dict[str, np.ndarray]:
        entry = self._cache.get(id(scene))
        if entry is not None and entry[0] is scene:
            return entry[1]
        value = make_observation(scene, self.obs)
        if self.max_size is not None and len(self._cache) >= self.max_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[id(scene)] = (scene, value)  # the scene is kept alive so that its id stays unique
        return value

    def batch(self, scenes: list[Scene]) -> np.ndarray | dict[str, np.ndarray]:
        """Stack the observations of several scenes (each computed once)."""
        return stack_observations([self(s) for s in scenes], self.obs)


def make_observation(scene: Scene, obs: str = "vector") -> np.ndarray | dict[str, np.ndarray]:
    """One scene's observation of kind ``obs`` ("vector", "bev" or "dict")."""
    if obs == "vector":
        return vector_observation(scene)
    if obs == "bev":
        return bev_observation(scene)
    if obs == "dict":
        return {"vector": vector_observation(scene), "bev": bev_observation(scene)}
    raise ValueError(f"obs must be one of {list(OBS_KINDS)}, got {obs!r}")


def stack_observations(items: list[Any], obs: str) -> np.ndarray | dict[str, np.ndarray]:
    if obs == "dict":
        return {k: np.stack([it[k] for it in items]) for k in ("vector", "bev")}
    return np.stack(items)


def build_observations(scenes: list[Scene], obs: str = "vector") -> np.ndarray | dict[str, np.ndarray]:
    """Observations of a batch of scenes, stacked: (N, OBS_DIM) float32 or (N, C, H, W) uint8."""
    return stack_observations([make_observation(s, obs) for s in scenes], obs)
