"""What the ego can hit at each step: the scene's real future, or PDM-Closed's forecast of it.

An :class:`Observation` holds, for each step, the boxes present at that step by key (``"agent:<i>"`` for the
scene's i-th agent, ``"red_light:<lane id>"`` for a red on-route connector), and for each key the object as
it was first seen, which is where NAVSIM reads an object's kind, speed and heading (docs/scoring.md section 3,
NC's stopped-agent test). Steps past the last frame hold nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import Polygon

from rtw_drive.scenes.scene import Scene
from rtw_drive.scoring.reference.constants import (
    FORECAST_LIMITS,
    FORECAST_RADIUS,
    FORECAST_STEPS,
    N_STATES,
    STOPPED_SPEED,
    TRAJECTORY_STEPS,
)
from rtw_drive.scoring.reference.map import SceneMap, agent_polygon, box_polygon, ego_center, ego_polygon

RED_LIGHT = "red_light"


@dataclass
class TrackedObject:
    """An object as first seen: ``kind`` is an agent kind or ``"red_light"``; ``speed`` is signed."""

    key: str
    kind: str
    speed: float = 0.0
    heading: float = 0.0

    @property
    def is_red_light(self) -> bool:
        return self.kind == RED_LIGHT

    @property
    def stopped(self) -> bool:
        """Static objects and red lights always; agents when their first-seen |speed| is <= 0.05 m/s."""
        return self.kind in ("static", RED_LIGHT) or abs(self.speed) <= STOPPED_SPEED


@dataclass
class Observation:
    """Boxes per step and the objects they belong to; ``ignored``: keys every plan ignores from the start."""

    frames: list[dict[str, Polygon]]
    objects: dict[str, TrackedObject]
    ignored: set[str] = field(default_factory=set)

    def at(self, t: int) -> dict[str, Polygon]:
        return self.frames[t] if 0 <= t < len(self.frames) else {}


def truth_observation(scene: Scene, m: SceneMap, version: str) -> Observation:
    """The scene's real future over the 41 steps (section 3).

    ``"pdms"`` (v1.1): the agents where present, nothing ignored. ``"epdms"`` (v2): also the red on-route
    connectors of each step, and every agent whose box touches the ego footprint at t = 0 removed from all steps.
    """
    ego0 = ego_polygon(*scene.ego.pose)
    frames: list[dict[str, Polygon]] = [{} for _ in range(N_STATES)]
    objects: dict[str, TrackedObject] = {}
    for i, agent in enumerate(scene.agents):
        key = f"agent:{i}"
        polys = [agent_polygon(agent, t) for t in range(N_STATES)]
        if version == "epdms" and polys[0] is not None and polys[0].intersects(ego0):
            continue
        for t, poly in enumerate(polys):
            if poly is None:
                continue
            frames[t][key] = poly
            if key not in objects:
                _, _, h, v = agent.states[t]
                objects[key] = TrackedObject(key, agent.kind, float(v), float(h))
    if version == "epdms":
        for t in range(N_STATES):
            for lane_id, poly in m.red_lights(t):
                key = f"{RED_LIGHT}:{lane_id}"
                frames[t][key] = poly
                objects.setdefault(key, TrackedObject(key, RED_LIGHT))
    return Observation(frames, objects)


def forecast_observation(scene: Scene, m: SceneMap) -> Observation:
    """PDM-Closed's forecast of the scene from t = 0 (section 4).

    The objects present at t = 0 whose centre lies within 100 m of the ego box centre, at most the nearest 50
    vehicles, 25 pedestrians, 10 cyclists and 50 static objects; agents move along their heading at their t = 0
    speed (backwards when it is negative) and are re-placed every 0.2 s; the on-route connectors red at t = 0 are
    fixed obstacles. Step t sees the forecast of step 2 * (t // 2), over the 5 s PDM-Closed plans (steps 0 ... 51).
    Objects touching the ego at t = 0 are ignored (a red connector only if the ego lies wholly inside it).
    """
    ego = scene.ego
    cx, cy = ego_center(*ego.pose)
    by_kind: dict[str, list[tuple[float, int]]] = {kind: [] for kind in FORECAST_LIMITS}
    for i, agent in enumerate(scene.agents):
        if not bool(agent.valid[0]):
            continue
        x, y = agent.states[0, :2]
        dist = float(np.hypot(x - cx, y - cy))
        if dist > FORECAST_RADIUS:
            continue
        by_kind[agent.kind].append((dist, i))
    chosen: list[int] = []
    for kind in ("static", "vehicle", "pedestrian", "cyclist"):
        ranked = sorted(by_kind[kind], key=lambda d: d[0])  # stable: ties keep the scene order
        chosen += [i for _, i in ranked[: FORECAST_LIMITS[kind]]]
    objects: dict[str, TrackedObject] = {}
    n_frames = TRAJECTORY_STEPS + FORECAST_STEPS
    samples = list(range(0, TRAJECTORY_STEPS + FORECAST_STEPS, FORECAST_STEPS))  # steps 0, 2, ..., 50
    sampled: list[dict[str, Polygon]] = [{} for _ in samples]
    for i in chosen:
        agent = scene.agents[i]
        key = f"agent:{i}"
        x, y, h, v = (float(a) for a in agent.states[0])
        objects[key] = TrackedObject(key, agent.kind, v, h)
        moving = agent.kind != "static"
        for k, step in enumerate(samples):
            shift = v * step * 0.1 if moving else 0.0
            sampled[k][key] = box_polygon(x + np.cos(h) * shift, y + np.sin(h) * shift, h, agent.length, agent.width)
    for lane_id, poly in m.red_lights(0):
        key = f"{RED_LIGHT}:{lane_id}"
        objects[key] = TrackedObject(key, RED_LIGHT)
        for frame in sampled:
            frame[key] = poly
    frames = [sampled[t // FORECAST_STEPS] for t in range(n_frames)]
    ego0 = ego_polygon(*ego.pose)
    ignored = set()
    for key, poly in sampled[0].items():
        if poly.intersects(ego0) and (not objects[key].is_red_light or ego0.within(poly)):
            ignored.add(key)
    return Observation(frames, objects, ignored)
