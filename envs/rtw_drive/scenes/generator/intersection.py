"""Signalised 4-way intersection scenes (straight, left and right turns): light phases, approach traffic,
vehicles leaving the intersection and pedestrians on the crosswalks.
"""

from __future__ import annotations

import numpy as np

from rtw_drive.scenes.generator.context import _Ctx
from rtw_drive.scenes.generator.suites import _Stream
from rtw_drive.scenes.generator.traffic import _KMH, _T, _idm_params, _static, _Veh, _vehicle_size, _walker
from rtw_drive.scenes.roads import RoadMap, build_intersection
from rtw_drive.scenes.scene import (
    LIGHT_GREEN,
    LIGHT_RED,
    LIGHT_YELLOW,
    N_STATES,
    TrafficLight,
)
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR


def _phase(rng: _Stream, scenario: str) -> tuple[np.ndarray, np.ndarray]:
    """Light states (41,) of the ego's phase (north-south) and of the crossing phase (east-west).

    Yellow lasts 3 s and an all-red interval of 1.5 s separates the phases (urban 40-50 km/h practice).
    """
    ns = np.full(N_STATES, LIGHT_GREEN)
    ew = np.full(N_STATES, LIGHT_RED)
    yellow, all_red = 3.0, 1.5
    if scenario == "red":
        ns[:] = LIGHT_RED
        ew[:] = LIGHT_GREEN
        t_y = float(rng.uniform(-2.0, 8.0))  # the crossing phase may end within the horizon
        ew[_T >= t_y] = LIGHT_YELLOW
        ew[_T >= t_y + yellow] = LIGHT_RED
    elif scenario == "red_to_green":
        t_g = float(rng.uniform(0.3, 3.0))
        ns[_T < t_g] = LIGHT_RED
        t_y = t_g - all_red - yellow
        ew[:] = LIGHT_RED
        ew[_T < t_g - all_red] = LIGHT_YELLOW
        ew[_T < t_y] = LIGHT_GREEN
    elif scenario == "green_to_yellow":
        t_y = float(rng.uniform(0.3, 3.0))
        ns[_T >= t_y] = LIGHT_YELLOW
        ns[_T >= t_y + yellow] = LIGHT_RED
    return ns, ew


def _intersection_scene(ctx: _Ctx, kind: str) -> None:
    rng, hard = ctx.rng, ctx.hard
    turn = kind.split("_", 1)[1]
    n = int(rng.choice([2, 2, 3]) if hard else rng.choice([1, 1, 2, 2, 3]))
    w = float(rng.uniform(3.0, 3.5))
    limit = float(rng.choice([40.0, 50.0, 50.0])) * _KMH
    radius = float(rng.uniform(8.0, 14.0))
    arm = 95.0
    rm = build_intersection(n, w, limit, radius, arm, shoulder=float(rng.uniform(0.4, 0.8)))
    ctx.rm = rm
    entry, exit_, conn = rm.info["entry"], rm.info["exit"], rm.info["connectors"]
    j = 0 if turn == "left" else n - 1 if turn == "right" else int(rng.integers(0, n))
    c_id = conn[(0, j, turn)]
    ego_exit = rm.lane(c_id).successors[0]
    ctx.set_route([entry[0][j], c_id, ego_exit])
    ctx.ego_group = entry[0][j]
    ctx.meta["turn"] = turn
    u = rng.random()
    scenario = "green" if u < 0.4 else "red" if u < 0.65 else "red_to_green" if u < 0.85 else "green_to_yellow"
    if turn == "left" and hard:
        scenario = "green" if u < 0.7 else "red_to_green"  # unprotected left turns across oncoming traffic
    ns, ew = _phase(rng, scenario)
    ctx.meta["light_scenario"] = scenario
    phase = [ns, ew, ns, ew]
    for (a, _j, _t), cid in sorted(conn.items(), key=lambda kv: kv[1]):
        # the states and stop point are copied (transformed) in _assemble
        ctx.lights.append(TrafficLight(lane_id=cid, states=phase[a], stop_point=rm.lane(cid).centerline[0]))
    stop_s = arm  # the stop line lies at the end of every entry lane
    ctx.route_lights.append((stop_s, ns))
    # ego: distance of its front bumper to the stop line and speed
    style = ctx.style
    v_turn = min(limit, np.sqrt(style.lateral_accel * (radius + 0.5 * w)))
    if scenario in ("red", "red_to_green") and rng.random() < 0.5:
        v0 = 0.0
        dist = float(rng.uniform(1.0, 3.0))
    else:
        v0 = float(limit * style.speed_factor * rng.uniform(0.6, 1.0))
        if turn != "straight":
            v0 = min(v0, v_turn + rng.uniform(0.0, 4.0))
        if scenario in ("red", "red_to_green"):
            dist = v0 * v0 / (2.0 * rng.uniform(1.2, 2.2)) + rng.uniform(3.0, 15.0)
        else:
            dist = float(rng.uniform(4.0, 45.0))
    dist = min(dist, arm - EGO_FRONT - 1.5 * v0 - 10.0)
    if turn != "straight":
        # a driver about to turn has already slowed: the turn speed is reachable at 1.5 m/s^2
        v0 = min(v0, float(np.sqrt(v_turn**2 + 2.0 * 1.5 * (dist + 4.0))))
    ctx.s0 = stop_s - EGO_FRONT - dist
    ctx.v0 = v0
    # vehicles on every entry lane: a queue at red, a flow at green
    for a in range(4):
        for jj in range(n):
            _approach_traffic(ctx, rm, a, jj, phase[a], turn, limit, is_ego_lane=(a == 0 and jj == j))
    # the ego lane: nothing may overlap the ego (queued cars ahead of it are pushed in front)
    ego_lo, ego_hi = ctx.s0 - EGO_REAR, ctx.s0 + EGO_FRONT
    ahead = [x for x in ctx.vehs if x.group == ctx.ego_group and x.s + 0.5 * x.length > ego_lo - 1.0]
    for x in ahead:
        if x.v == 0.0 and x.s - 0.5 * x.length < ego_hi + 1.5:
            # a stopped queue reaches the ego: the ego is the last car of the queue instead
            ctx.s0 = min(ctx.s0, x.s - 0.5 * x.length - EGO_FRONT - rng.uniform(1.5, 3.0))
            ctx.v0 = 0.0
    for x in ahead:
        g = x.s - 0.5 * x.length - (ctx.s0 + EGO_FRONT)
        if x.v == 0.0 and g > 0.0:
            # approaching the end of a stopped queue: slow enough to stop behind it at 1.8 m/s^2
            ctx.v0 = min(ctx.v0, float(np.sqrt(2.0 * 1.8 * max(g - 4.0, 0.0))))
    if ctx.s0 < 1.5 * ctx.v0 + 5.0:
        ctx.s0 = 1.5 * ctx.v0 + 5.0
    ctx.vehs = [x for x in ctx.vehs if not (x.group == ctx.ego_group and abs(x.s - ctx.s0 - 1.5) < 0.5 * x.length + 5.0)]
    # vehicles already beyond the intersection on the exit lanes, moving away
    for a in range(4):
        for jj in range(n):
            if rng.random() < (0.35 if hard else 0.2):
                L, W, sub = _vehicle_size(rng, False)
                p = rm.paths[exit_[a][jj]]
                s = rng.uniform(20.0, 60.0)
                ctx.vehs.append(_Veh(p, s, limit * 0.9, limit, L, W, exit_[a][jj], subtype=sub, **_idm_params(rng, hard)))
    # pedestrians on the crosswalks at the four arms
    _intersection_crosswalks(ctx, rm, phase, n, w)


def _approach_traffic(
    ctx: _Ctx, rm: RoadMap, a: int, jj: int, ph: np.ndarray, turn: str, limit: float, is_ego_lane: bool
) -> None:
    """Vehicles on entry lane ``jj`` of arm ``a`` with light states ``ph``."""
    rng, hard = ctx.rng, ctx.hard
    n = len(rm.info["entry"][a])
    conn = rm.info["connectors"]
    lane_id = rm.info["entry"][a][jj]
    stop_s = rm.paths[lane_id].length
    hw = (0.9, 2.0) if hard else (1.3, 3.5)
    moving = ph[0] != LIGHT_RED
    options = ["straight"]
    if jj == n - 1:
        options.append("right")
    if jj == 0 and not moving:
        options.append("left")  # agents never turn left across a flowing oncoming stream
    if a == 2 and turn == "left":
        options = ["straight"] + (["right"] if jj == n - 1 else [])
    count = rng.integers(0, 4 if hard else 3)
    if is_ego_lane:
        count = rng.integers(0, 3)
    elif a in (1, 3) and moving:
        count = rng.integers(0, 3 if hard else 2)
    if not moving:
        s_next = stop_s - 1.5
    elif is_ego_lane:
        s_next = ctx.s0 + EGO_FRONT + 8.0 + ctx.v0 * rng.uniform(*hw)
    elif (ph[:21] == LIGHT_GREEN).all():  # green for 2 s more at least
        s_next = stop_s + rng.uniform(-5.0, 30.0)  # possibly crossing the box already
    else:
        s_next = stop_s - rng.uniform(8.0, 30.0)  # the phase ends soon: not in the box
    for _ in range(count):
        L, W, sub = _vehicle_size(rng, False)
        centre = s_next + 0.5 * L if moving else s_next - 0.5 * L
        t_sel = str(rng.choice(options))
        cid = conn.get((a, jj, t_sel), conn[(a, jj, "straight")])
        path = rm.chain([lane_id, cid, rm.lane(cid).successors[0]])
        v = 0.0
        if moving:
            v = limit * rng.uniform(0.7, 1.0)
            if t_sel != "straight":
                v = min(v, 7.0)
        veh = _Veh(path, centre, v, limit * rng.uniform(0.9, 1.05), L, W, lane_id, stop_s=stop_s, light=ph, subtype=sub,
                   **_idm_params(rng, hard))  # fmt: skip
        veh.release_s = stop_s + 8.0 if t_sel != "straight" else np.inf
        if centre > 4.0 + 0.5 * L:
            ctx.vehs.append(veh)
        if moving:
            s_next = centre - 0.5 * L - 2.0 - max(v, 3.0) * rng.uniform(*hw) - rng.uniform(0.0, 10.0)
            if s_next < 10.0:
                break
        else:
            s_next = centre - 0.5 * L - rng.uniform(1.5, 3.0)


def _intersection_crosswalks(ctx: _Ctx, rm: RoadMap, phase: list[np.ndarray], n: int, w: float) -> None:
    rng = ctx.rng
    b, half_road = rm.info["half"], rm.info["road_half"]
    cw_w = float(rng.uniform(3.0, 4.0))
    n_peds = int(rng.integers(1, 5) if ctx.hard else rng.integers(0, 4))
    for a in range(4):
        _, u, r = rm.info["geo"][a]
        d0 = b - 0.5 - cw_w
        c = -u * (d0 + 0.5 * cw_w)
        ext = half_road + 2.0
        poly = np.stack(
            [
                c - 0.5 * cw_w * u + ext * r,
                c + 0.5 * cw_w * u + ext * r,
                c + 0.5 * cw_w * u - ext * r,
                c - 0.5 * cw_w * u - ext * r,
            ]
        )
        ctx.crosswalks.append(poly)
    for _ in range(n_peds):
        a = int(rng.integers(0, 4))
        _, u, r = rm.info["geo"][a]
        c = -u * (b - 0.5 - 0.5 * cw_w)
        # pedestrians cross an arm with the phase of the traffic running parallel to them
        parallel = phase[(a + 1) % 4]
        walk = parallel[0] == LIGHT_GREEN
        side = 1.0 if rng.random() < 0.5 else -1.0
        along = rng.uniform(-0.4, 0.4) * cw_w
        length, width = float(rng.uniform(0.45, 0.65)), float(rng.uniform(0.55, 0.75))
        speed = float(rng.uniform(1.0, 1.6))
        if walk and rng.random() < 0.8:
            start = c + along * u + side * (half_road + rng.uniform(0.5, 1.5)) * r
            frac = rng.uniform(-0.3, 0.9)  # how far across they are at t = 0 (negative: starting soon)
            span = 2 * half_road + 2.0
            start = start - side * r * max(frac, 0.0) * span
            heading = float(np.arctan2(-side * r[1], -side * r[0]))
            t0 = max(-frac, 0.0) * 3.0
            remaining = span * (1.0 - max(frac, 0.0)) + 1.0
            st = _walker(float(start[0]), float(start[1]), heading, speed, t0, t0 + remaining / speed)
        else:
            pos = c + along * u + side * (half_road + rng.uniform(0.8, 2.0)) * r
            heading = float(np.arctan2(-side * r[1], -side * r[0]))
            st = _static(float(pos[0]), float(pos[1]), heading)
        ctx.add_other("pedestrian", length, width, st, "adult")
