"""PDM-Closed's constant-velocity forecast of the scene at t = 0 (docs/scoring.md section 4).

The forecast holds the objects present at t = 0 whose box centre lies within 100 m of the ego box centre
(at most the nearest 50 vehicles, 25 pedestrians, 10 cyclists and 50 static objects), each moved along its
heading at its t = 0 speed (backwards when that speed is negative) and re-placed every 0.2 s: state ``t``
sees the objects where they are at 0.2 * floor(t / 2) s. Static objects stay put. The on-route lane
connectors (:mod:`rtw_drive.scoring.route_lanes`) whose light is red at t = 0 are fixed obstacles for the
whole forecast.

Objects whose box touches the ego footprint at t = 0 are *collided*: PDM-Closed never follows them and its
selection ignores them. A red connector counts as collided only if the ego footprint lies wholly inside it.

The forecast is indexed like NAVSIM's occupancy map: the objects (static ones first, then vehicles,
pedestrians and cyclists, each group nearest first), then the red connectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from rtw_drive.scenes.scene import DT, LIGHT_RED, Scene
from rtw_drive.scoring.geometry import (
    EGO_HALF_LENGTH,
    EGO_HALF_WIDTH,
    box_corners,
    ego_box_centers,
    lane_polygon,
    obb_intersect,
)
from rtw_drive.scoring.route_lanes import DEFAULT_ROUTE_LANES, on_route_lane_ids

#: Objects farther than this from the ego box centre (box centre to box centre, m) are left out.
RADIUS = 100.0
#: At most this many objects of each kind, the nearest ones.
MAX_OBJECTS = {"vehicle": 50, "pedestrian": 25, "cyclist": 10, "static": 50}
#: The order of the kinds in the forecast's index.
KIND_ORDER = ("static", "vehicle", "pedestrian", "cyclist")
#: States between re-placements of the forecast agents (0.2 s).
RESOLUTION = 2


@dataclass(frozen=True)
class Forecast:
    """Objects (K of them) and red connectors (R) of the forecast; see the module docstring."""

    center: np.ndarray  #: (K, 2) box centres at t = 0
    heading: np.ndarray  #: (K,)
    half_length: np.ndarray  #: (K,)
    half_width: np.ndarray  #: (K,)
    velocity: np.ndarray  #: (K, 2) m/s, zero for static objects
    speed: np.ndarray  #: (K,) |speed| at t = 0, zero for static objects
    is_agent: np.ndarray  #: (K,) True for vehicles, pedestrians and cyclists
    collided: np.ndarray  #: (K,) box touching the ego footprint at t = 0
    agent_index: np.ndarray  #: (K,) index into ``scene.agents``
    red_polygons: np.ndarray  #: (R,) shapely polygons of the red on-route connectors
    red_collided: np.ndarray  #: (R,) ego footprint wholly inside the connector at t = 0
    red_lane_ids: tuple[int, ...] = ()

    @property
    def n_objects(self) -> int:
        return len(self.center)

    def centers(self, step: int | np.ndarray) -> np.ndarray:
        """Object box centres as forecast for state ``step`` (shape (K, 2), or (..., K, 2) for an array)."""
        shown = RESOLUTION * (np.asarray(step) // RESOLUTION) * DT
        return self.center + np.asarray(shown)[..., None, None] * self.velocity

    def object_polygons(self, step: int, index: np.ndarray | None = None) -> np.ndarray:
        """Shapely boxes of the objects (all K, or those of ``index``) at state ``step``."""
        i = slice(None) if index is None else np.asarray(index, dtype=np.int64)
        c = self.centers(step)[i]
        return shapely.polygons(box_corners(c[:, 0], c[:, 1], self.heading[i], self.half_length[i], self.half_width[i]))


def build_forecast(scene: Scene, route_lanes: str = DEFAULT_ROUTE_LANES) -> Forecast:
    """The forecast of ``scene`` at t = 0, with the red connectors among the on-route lanes of ``route_lanes``."""
    pose = np.asarray(scene.ego.pose, dtype=np.float64)
    ego_center = ego_box_centers(pose[None])[0]
    candidates: dict[str, list[tuple[float, int]]] = {kind: [] for kind in KIND_ORDER}
    for i, agent in enumerate(scene.agents):
        if not bool(np.asarray(agent.valid)[0]):
            continue
        x, y = np.asarray(agent.states, dtype=np.float64)[0, :2]
        distance = float(np.hypot(x - ego_center[0], y - ego_center[1]))
        if distance <= RADIUS:
            candidates[agent.kind].append((distance, i))
    index: list[int] = []
    for kind in KIND_ORDER:
        nearest = sorted(candidates[kind])[: MAX_OBJECTS[kind]]  # stable: equal distances keep scene order
        index.extend(i for _, i in nearest)
    idx = np.array(index, dtype=np.int64)
    first = np.array([np.asarray(scene.agents[i].states, dtype=np.float64)[0] for i in idx]).reshape(-1, 4)
    half_length = np.array([scene.agents[i].length / 2.0 for i in idx])
    half_width = np.array([scene.agents[i].width / 2.0 for i in idx])
    is_agent = np.array([scene.agents[i].kind != "static" for i in idx], dtype=bool)
    direction = np.stack([np.cos(first[:, 2]), np.sin(first[:, 2])], axis=-1)
    velocity = np.where(is_agent[:, None], first[:, 3:4] * direction, 0.0)
    collided = obb_intersect(ego_center[0], ego_center[1], pose[2], EGO_HALF_LENGTH, EGO_HALF_WIDTH, first[:, 0],
                             first[:, 1], first[:, 2], half_length, half_width)  # fmt: skip
    red, red_ids = _red_connectors(scene, route_lanes)
    ego_box = shapely.polygons(box_corners(ego_center[0], ego_center[1], pose[2], EGO_HALF_LENGTH, EGO_HALF_WIDTH))
    red_collided = np.array([bool(shapely.within(ego_box, poly)) for poly in red], dtype=bool)
    return Forecast(
        center=first[:, :2].copy(),
        heading=first[:, 2].copy(),
        half_length=half_length,
        half_width=half_width,
        velocity=velocity,
        speed=np.where(is_agent, np.abs(first[:, 3]), 0.0),
        is_agent=is_agent,
        collided=np.asarray(collided, dtype=bool).reshape(-1),
        agent_index=idx,
        red_polygons=np.array(red, dtype=object),
        red_collided=red_collided,
        red_lane_ids=tuple(red_ids),
    )


def _red_connectors(scene: Scene, route_lanes: str) -> tuple[list, list[int]]:
    lanes = scene.lane_by_id
    route = set(on_route_lane_ids(scene, route_lanes))
    polys, ids = [], []
    for light in scene.traffic_lights:
        lane = lanes.get(light.lane_id)
        if lane is None or light.lane_id not in route or int(np.asarray(light.states)[0]) != LIGHT_RED:
            continue
        poly = lane_polygon(lane)
        shapely.prepare(poly)
        polys.append(poly)
        ids.append(int(light.lane_id))
    return polys, ids
