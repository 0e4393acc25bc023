"""Scenes: plain data describing one driving query (map, agents, ego, route, human trajectory).

A :class:`Scene` holds everything the scorer needs and nothing it has to compute. It can represent
real maps (arbitrary lane polylines, non-convex drivable areas, lane connectors) as well as the
generated ones. All coordinates are in one scene (world) frame, in metres and radians; plans are
given in the ego's rear-axle frame at t = 0 and transformed with :meth:`Scene.plan_to_world`.

Time: 41 states at 10 Hz over 4 s (index 0 is t = 0), see ``docs/scoring.md`` section 1.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

N_STATES = 41  #: 10 Hz over 4 s, including t = 0
DT = 0.1  #: seconds between states
N_PLAN = 8  #: plan poses at 0.5 s, 1.0 s, ..., 4.0 s
PLAN_DT = 0.5
PLAN_STEP = 5  #: states between plan poses
N_PAST = 16  #: 1.5 s of past poses at 10 Hz, including t = 0

AGENT_KINDS = ("vehicle", "pedestrian", "cyclist", "static")
STATIC_SUBTYPES = ("cone", "barrier", "sign", "generic")
AREA_KINDS = ("road", "intersection", "car_park")
COMMANDS = ("left", "straight", "right")
LIGHT_GREEN, LIGHT_YELLOW, LIGHT_RED, LIGHT_UNKNOWN = 0, 1, 2, 3


class SceneValidationError(ValueError):
    """Raised by :meth:`Scene.from_dict` / :meth:`Scene.validate`; the message names the field."""


def _arr(value: Any, path: str, shape: tuple[int | None, ...], dtype: Any = np.float64) -> np.ndarray:
    try:
        out = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise SceneValidationError(f"{path}: cannot convert to a {np.dtype(dtype).name} array ({exc})") from exc
    if out.ndim != len(shape) or any(s is not None and s != o for s, o in zip(shape, out.shape, strict=True)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise SceneValidationError(f"{path}: expected shape {want}, got {out.shape}")
    if out.dtype.kind == "f" and not np.all(np.isfinite(out)):
        raise SceneValidationError(f"{path}: contains NaN or inf")
    return out


def _get(d: dict, key: str, path: str) -> Any:
    if not isinstance(d, dict):
        raise SceneValidationError(f"{path}: expected a mapping, got {type(d).__name__}")
    if key not in d:
        raise SceneValidationError(f"{path}.{key}: missing required field")
    return d[key]


def _choice(value: Any, path: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise SceneValidationError(f"{path}: {value!r} is not one of {list(allowed)}")
    return str(value)


def _opt_int(value: Any, path: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise SceneValidationError(f"{path}: expected an integer id or null, got {value!r}")
    return int(value)


def _int_list(value: Any, path: str) -> list[int]:
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise SceneValidationError(f"{path}: expected a list of integer ids, got {type(value).__name__}")
    return [_opt_int(v, f"{path}[{i}]") for i, v in enumerate(value)]  # type: ignore[misc]


@dataclass
class Lane:
    """A lane (or a lane connector inside an intersection).

    The centreline runs in the driving direction. ``width`` is given per centreline vertex; left and
    right boundaries are optional (real maps have them, generated ones derive them from the width).

    :param id: unique lane id within the scene
    :param centerline: (N, 2) polyline, N >= 2, in the driving direction
    :param width: (N,) lane width at each centreline vertex
    :param speed_limit: m/s, or None if unknown (the scorer then assumes 15 m/s)
    :param successors: ids of the lanes this one leads into
    :param predecessors: ids of the lanes leading into this one
    :param left_neighbor: id of the adjacent lane on the left, or None
    :param right_neighbor: id of the adjacent lane on the right, or None
    :param is_connector: True for a lane connector inside an intersection
    :param intersection_id: id of the intersection a connector belongs to
    :param left_boundary: optional (M, 2) polyline
    :param right_boundary: optional (M, 2) polyline
    """

    id: int
    centerline: np.ndarray
    width: np.ndarray
    speed_limit: float | None = None
    successors: list[int] = field(default_factory=list)
    predecessors: list[int] = field(default_factory=list)
    left_neighbor: int | None = None
    right_neighbor: int | None = None
    is_connector: bool = False
    intersection_id: int | None = None
    left_boundary: np.ndarray | None = None
    right_boundary: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": int(self.id),
            "centerline": np.asarray(self.centerline).tolist(),
            "width": np.asarray(self.width).tolist(),
            "speed_limit": None if self.speed_limit is None else float(self.speed_limit),
            "successors": [int(v) for v in self.successors],
            "predecessors": [int(v) for v in self.predecessors],
            "left_neighbor": self.left_neighbor,
            "right_neighbor": self.right_neighbor,
            "is_connector": bool(self.is_connector),
            "intersection_id": self.intersection_id,
            "left_boundary": None if self.left_boundary is None else np.asarray(self.left_boundary).tolist(),
            "right_boundary": None if self.right_boundary is None else np.asarray(self.right_boundary).tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict, path: str = "lane") -> Lane:
        centerline = _arr(_get(d, "centerline", path), f"{path}.centerline", (None, 2))
        if len(centerline) < 2:
            raise SceneValidationError(f"{path}.centerline: needs at least 2 points, got {len(centerline)}")
        width = np.asarray(_get(d, "width", path), dtype=np.float64)
        if width.ndim == 0:
            width = np.full(len(centerline), float(width))
        width = _arr(width, f"{path}.width", (len(centerline),))
        if np.any(width <= 0):
            raise SceneValidationError(f"{path}.width: widths must be > 0")
        speed_limit = d.get("speed_limit")
        if speed_limit is not None:
            speed_limit = float(speed_limit)
            if not np.isfinite(speed_limit) or speed_limit <= 0:
                raise SceneValidationError(f"{path}.speed_limit: must be a positive number or null, got {speed_limit}")
        lb, rb = d.get("left_boundary"), d.get("right_boundary")
        return cls(
            id=_opt_int(_get(d, "id", path), f"{path}.id"),  # type: ignore[arg-type]
            centerline=centerline,
            width=width,
            speed_limit=speed_limit,
            successors=_int_list(d.get("successors", []), f"{path}.successors"),
            predecessors=_int_list(d.get("predecessors", []), f"{path}.predecessors"),
            left_neighbor=_opt_int(d.get("left_neighbor"), f"{path}.left_neighbor"),
            right_neighbor=_opt_int(d.get("right_neighbor"), f"{path}.right_neighbor"),
            is_connector=bool(d.get("is_connector", False)),
            intersection_id=_opt_int(d.get("intersection_id"), f"{path}.intersection_id"),
            left_boundary=None if lb is None else _arr(lb, f"{path}.left_boundary", (None, 2)),
            right_boundary=None if rb is None else _arr(rb, f"{path}.right_boundary", (None, 2)),
        )


@dataclass
class DrivableArea:
    """A drivable polygon: ``kind`` is "road", "intersection" or "car_park".

    :param exterior: (N, 2) polygon ring (not closed: first point is not repeated)
    :param holes: list of (M, 2) interior rings
    """

    kind: str
    exterior: np.ndarray
    holes: list[np.ndarray] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "exterior": np.asarray(self.exterior).tolist(),
            "holes": [np.asarray(h).tolist() for h in self.holes],
        }

    @classmethod
    def from_dict(cls, d: dict, path: str = "drivable_area") -> DrivableArea:
        exterior = _arr(_get(d, "exterior", path), f"{path}.exterior", (None, 2))
        if len(exterior) < 3:
            raise SceneValidationError(f"{path}.exterior: a polygon needs at least 3 points, got {len(exterior)}")
        holes = d.get("holes", [])
        return cls(
            kind=_choice(_get(d, "kind", path), f"{path}.kind", AREA_KINDS),
            exterior=exterior,
            holes=[_arr(h, f"{path}.holes[{i}]", (None, 2)) for i, h in enumerate(holes)],
        )


@dataclass
class TrafficLight:
    """The light controlling one lane connector, with its state at each of the 41 steps.

    :param lane_id: id of the controlled lane connector
    :param states: (41,) int: 0 green, 1 yellow, 2 red, 3 unknown
    :param stop_point: optional (2,) position of the stop line (for observations and rendering)
    """

    lane_id: int
    states: np.ndarray
    stop_point: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "lane_id": int(self.lane_id),
            "states": np.asarray(self.states).astype(int).tolist(),
            "stop_point": None if self.stop_point is None else np.asarray(self.stop_point).tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict, path: str = "traffic_light") -> TrafficLight:
        states = _arr(_get(d, "states", path), f"{path}.states", (N_STATES,), dtype=np.int64)
        if np.any((states < 0) | (states > 3)):
            raise SceneValidationError(f"{path}.states: values must be 0 (green), 1 (yellow), 2 (red) or 3 (unknown)")
        sp = d.get("stop_point")
        return cls(
            lane_id=_opt_int(_get(d, "lane_id", path), f"{path}.lane_id"),  # type: ignore[arg-type]
            states=states,
            stop_point=None if sp is None else _arr(sp, f"{path}.stop_point", (2,)),
        )


@dataclass
class Agent:
    """Another road user or object, non-reactive: it follows ``states`` whatever the ego does.

    :param id: agent id
    :param kind: "vehicle", "pedestrian", "cyclist" or "static"
    :param length: box length (m)
    :param width: box width (m)
    :param states: (41, 4) x, y, heading, speed of the box centre at each step
    :param valid: (41,) bool, False where the agent is not present (recorded data)
    :param subtype: for static objects "cone", "barrier", "sign" or "generic"; free text otherwise
    """

    id: int
    kind: str
    length: float
    width: float
    states: np.ndarray
    valid: np.ndarray | None = None
    subtype: str | None = None

    def __post_init__(self) -> None:
        if self.valid is None:
            self.valid = np.ones(N_STATES, dtype=bool)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": int(self.id),
            "kind": self.kind,
            "length": float(self.length),
            "width": float(self.width),
            "states": np.asarray(self.states).tolist(),
            "valid": np.asarray(self.valid).astype(bool).tolist(),
            "subtype": self.subtype,
        }

    @classmethod
    def from_dict(cls, d: dict, path: str = "agent") -> Agent:
        kind = _choice(_get(d, "kind", path), f"{path}.kind", AGENT_KINDS)
        subtype = d.get("subtype")
        if kind == "static" and subtype is not None:
            subtype = _choice(subtype, f"{path}.subtype", STATIC_SUBTYPES)
        length, width = float(_get(d, "length", path)), float(_get(d, "width", path))
        for name, v in (("length", length), ("width", width)):
            if not np.isfinite(v) or v <= 0:
                raise SceneValidationError(f"{path}.{name}: must be > 0, got {v}")
        valid = d.get("valid")
        return cls(
            id=_opt_int(_get(d, "id", path), f"{path}.id"),  # type: ignore[arg-type]
            kind=kind,
            length=length,
            width=width,
            states=_arr(_get(d, "states", path), f"{path}.states", (N_STATES, 4)),
            valid=None if valid is None else _arr(valid, f"{path}.valid", (N_STATES,), dtype=bool),
            subtype=subtype,
        )


@dataclass
class EgoState:
    """The ego at t = 0 and its recent past.

    :param pose: (3,) x, y, heading of the rear axle in the scene frame
    :param speed: m/s
    :param acceleration: longitudinal, m/s^2
    :param yaw_rate: rad/s
    :param past_poses: (16, 3) rear-axle poses at t = -1.5, -1.4, ..., 0 s in the scene frame
        (the last row equals ``pose``)
    :param past_speeds: optional (16,) recorded speeds at the past poses (the last one ``speed``); None (the
        default): the scorers derive them from the poses (docs/scoring.md section 3, HC). NAVSIM reads them from
        its logs; scenes imported from NAVSIM metric caches carry them
    :param past_accelerations: optional (16,) recorded longitudinal accelerations at the past poses (the last one
        ``acceleration``); None: derived from the speeds
    """

    pose: np.ndarray
    speed: float
    acceleration: float
    yaw_rate: float
    past_poses: np.ndarray
    past_speeds: np.ndarray | None = None
    past_accelerations: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {
            "pose": np.asarray(self.pose).tolist(),
            "speed": float(self.speed),
            "acceleration": float(self.acceleration),
            "yaw_rate": float(self.yaw_rate),
            "past_poses": np.asarray(self.past_poses).tolist(),
        }
        for name in ("past_speeds", "past_accelerations"):
            if getattr(self, name) is not None:
                out[name] = np.asarray(getattr(self, name)).tolist()
        return out

    @classmethod
    def from_dict(cls, d: dict, path: str = "ego") -> EgoState:
        return cls(
            pose=_arr(_get(d, "pose", path), f"{path}.pose", (3,)),
            speed=float(_arr(_get(d, "speed", path), f"{path}.speed", ())),
            acceleration=float(_arr(_get(d, "acceleration", path), f"{path}.acceleration", ())),
            yaw_rate=float(_arr(_get(d, "yaw_rate", path), f"{path}.yaw_rate", ())),
            past_poses=_arr(_get(d, "past_poses", path), f"{path}.past_poses", (N_PAST, 3)),
            **{
                name: _arr(d[name], f"{path}.{name}", (N_PAST,))
                for name in ("past_speeds", "past_accelerations")
                if d.get(name) is not None
            },
        )


@dataclass
class Scene:
    """One driving query.

    :param scene_id: unique name, e.g. ``"navtest/000123"`` or ``"USA_US101-4_1_T-1/ego12/t30"``
    :param lanes: all lanes and lane connectors
    :param drivable_areas: drivable polygons (road, intersection, car park)
    :param ego: the ego at t = 0 and its past
    :param agents: other road users and objects
    :param route_lane_ids: the lane ids the route follows, in order
    :param route_centerline: (N, 2) the route's centreline polyline (EP's arc length is measured along it)
    :param command: navigation command, "left", "straight" or "right"
    :param human_states: (41, 4) x, y, heading, speed of the human ego trajectory (rear axle), scene frame
    :param traffic_lights: lights per lane connector
    :param crosswalks: (N, 2) polygons
    :param scene_type: generator label (e.g. "straight_lead_braking"), free text for imported scenes
    :param metadata: free JSON-serialisable extras (suite, seed, source file, driver style, ...)
    :param ep_reference: optional (41, 3) world-frame rear-axle poses at t = 0, 0.1, ..., 4 s: EP's reference
        trajectory, given instead of the one PDM-Closed computes (docs/scoring.md section 4). Scenes imported
        from NAVSIM metric caches carry the PDM-Closed trajectory the cache stores (docs/navsim.md); both
        scorers then track and score it like a plan and do not run PDM-Closed. None (the default): PDM-Closed
        runs on the scene
    """

    scene_id: str
    lanes: list[Lane]
    drivable_areas: list[DrivableArea]
    ego: EgoState
    agents: list[Agent]
    route_lane_ids: list[int]
    route_centerline: np.ndarray
    command: str
    human_states: np.ndarray
    traffic_lights: list[TrafficLight] = field(default_factory=list)
    crosswalks: list[np.ndarray] = field(default_factory=list)
    scene_type: str = "generic"
    metadata: dict[str, Any] = field(default_factory=dict)
    ep_reference: np.ndarray | None = None

    # ------------------------------------------------------------------ frames
    @property
    def ego_pose(self) -> np.ndarray:
        return self.ego.pose

    def world_to_ego(self, xy_h: np.ndarray) -> np.ndarray:
        """Transform (..., 2) points or (..., 3) poses from the scene frame into the ego frame at t = 0."""
        x0, y0, h0 = self.ego.pose
        c, s = np.cos(h0), np.sin(h0)
        pts = np.asarray(xy_h, dtype=np.float64)
        dx, dy = pts[..., 0] - x0, pts[..., 1] - y0
        out = [c * dx + s * dy, -s * dx + c * dy]
        if pts.shape[-1] >= 3:
            out.append(_wrap(pts[..., 2] - h0))
        return np.stack(out, axis=-1)

    def plan_to_world(self, plan: np.ndarray) -> np.ndarray:
        """Transform (..., 3) ego-frame poses (or (..., 2) points) into the scene frame."""
        x0, y0, h0 = self.ego.pose
        c, s = np.cos(h0), np.sin(h0)
        p = np.asarray(plan, dtype=np.float64)
        out = [x0 + c * p[..., 0] - s * p[..., 1], y0 + s * p[..., 0] + c * p[..., 1]]
        if p.shape[-1] >= 3:
            out.append(_wrap(p[..., 2] + h0))
        return np.stack(out, axis=-1)

    @property
    def human_plan(self) -> np.ndarray:
        """The human trajectory as a plan: (8, 3) poses at 0.5 s ... 4.0 s in the ego frame."""
        return self.world_to_ego(self.human_states[PLAN_STEP::PLAN_STEP, :3])

    @property
    def lane_by_id(self) -> dict[int, Lane]:
        return {lane.id: lane for lane in self.lanes}

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        return {
            "scene_id": self.scene_id,
            "lanes": [lane.to_dict() for lane in self.lanes],
            "drivable_areas": [a.to_dict() for a in self.drivable_areas],
            "ego": self.ego.to_dict(),
            "agents": [a.to_dict() for a in self.agents],
            "route_lane_ids": [int(v) for v in self.route_lane_ids],
            "route_centerline": np.asarray(self.route_centerline).tolist(),
            "command": self.command,
            "human_states": np.asarray(self.human_states).tolist(),
            "traffic_lights": [t.to_dict() for t in self.traffic_lights],
            "crosswalks": [np.asarray(c).tolist() for c in self.crosswalks],
            "scene_type": self.scene_type,
            "metadata": self.metadata,
            **({} if self.ep_reference is None else {"ep_reference": np.asarray(self.ep_reference).tolist()}),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_json(cls, text: str) -> Scene:
        return cls.from_dict(json.loads(text))

    @classmethod
    def from_dict(cls, d: dict) -> Scene:
        """Build and validate a scene; an invalid dict raises :class:`SceneValidationError` naming the field."""
        p = "scene"
        lanes = [Lane.from_dict(x, f"{p}.lanes[{i}]") for i, x in enumerate(_get(d, "lanes", p))]
        areas = [DrivableArea.from_dict(x, f"{p}.drivable_areas[{i}]") for i, x in enumerate(_get(d, "drivable_areas", p))]
        agents = [Agent.from_dict(x, f"{p}.agents[{i}]") for i, x in enumerate(_get(d, "agents", p))]
        lights = [TrafficLight.from_dict(x, f"{p}.traffic_lights[{i}]") for i, x in enumerate(d.get("traffic_lights", []))]
        crosswalks = [_arr(c, f"{p}.crosswalks[{i}]", (None, 2)) for i, c in enumerate(d.get("crosswalks", []))]
        metadata = d.get("metadata", {})
        ref = d.get("ep_reference")
        if not isinstance(metadata, dict):
            raise SceneValidationError(f"{p}.metadata: expected a mapping, got {type(metadata).__name__}")
        scene = cls(
            scene_id=str(_get(d, "scene_id", p)),
            lanes=lanes,
            drivable_areas=areas,
            ego=EgoState.from_dict(_get(d, "ego", p), f"{p}.ego"),
            agents=agents,
            route_lane_ids=_int_list(_get(d, "route_lane_ids", p), f"{p}.route_lane_ids"),
            route_centerline=_arr(_get(d, "route_centerline", p), f"{p}.route_centerline", (None, 2)),
            command=_choice(_get(d, "command", p), f"{p}.command", COMMANDS),
            human_states=_arr(_get(d, "human_states", p), f"{p}.human_states", (N_STATES, 4)),
            traffic_lights=lights,
            crosswalks=crosswalks,
            scene_type=str(d.get("scene_type", "generic")),
            metadata=metadata,
            ep_reference=None if ref is None else _arr(ref, f"{p}.ep_reference", (N_STATES, 3)),
        )
        scene.validate()
        return scene

    def validate(self) -> None:
        """Check cross-references (ids, route); raises :class:`SceneValidationError` naming the field."""
        ids = [lane.id for lane in self.lanes]
        if len(set(ids)) != len(ids):
            raise SceneValidationError("scene.lanes: lane ids must be unique")
        known = set(ids)
        for i, lane in enumerate(self.lanes):
            for name in ("successors", "predecessors"):
                for j, v in enumerate(getattr(lane, name)):
                    if v not in known:
                        raise SceneValidationError(f"scene.lanes[{i}].{name}[{j}]: unknown lane id {v}")
            for name in ("left_neighbor", "right_neighbor"):
                v = getattr(lane, name)
                if v is not None and v not in known:
                    raise SceneValidationError(f"scene.lanes[{i}].{name}: unknown lane id {v}")
        for j, v in enumerate(self.route_lane_ids):
            if v not in known:
                raise SceneValidationError(f"scene.route_lane_ids[{j}]: unknown lane id {v}")
        for j, t in enumerate(self.traffic_lights):
            if t.lane_id not in known:
                raise SceneValidationError(f"scene.traffic_lights[{j}].lane_id: unknown lane id {t.lane_id}")
        if len(self.route_centerline) < 2:
            raise SceneValidationError("scene.route_centerline: needs at least 2 points")
        if not self.drivable_areas:
            raise SceneValidationError("scene.drivable_areas: at least one drivable polygon is required")


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
