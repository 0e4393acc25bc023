"""Assembly of a built scene: agents that overlap at t = 0 or would clash later are dropped, the human
drives (:func:`rtw_drive.scenes.driver.drive`), its followers are simulated, and everything goes through
one random rigid transform into a :class:`~rtw_drive.scenes.scene.Scene`.
"""

from __future__ import annotations

from itertools import accumulate

import numpy as np

from rtw_drive.scenes.driver import drive
from rtw_drive.scenes.generator.context import _Ctx
from rtw_drive.scenes.generator.traffic import _simulate
from rtw_drive.scenes.roads import Polyline
from rtw_drive.scenes.scene import (
    N_STATES,
    Agent,
    DrivableArea,
    EgoState,
    Scene,
    TrafficLight,
)
from rtw_drive.scenes.vehicle import EGO_LENGTH, EGO_REAR, EGO_WIDTH


def _rot(theta: float, tx: float, ty: float):
    c, s = np.cos(theta), np.sin(theta)

    def pts(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        out = np.empty_like(p)
        out[..., 0] = c * p[..., 0] - s * p[..., 1] + tx
        out[..., 1] = s * p[..., 0] + c * p[..., 1] + ty
        if p.shape[-1] > 2:
            out[..., 2] = (p[..., 2] + theta + np.pi) % (2 * np.pi) - np.pi
            out[..., 3:] = p[..., 3:]
        return out.round(6, out=out)

    return pts


_TRIU: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(n, 1)``, cached (scenes have a few dozen agents at most)."""
    out = _TRIU.get(n)
    if out is None:
        out = _TRIU[n] = np.triu_indices(n, 1)
    return out


def _overlaps(boxes: np.ndarray) -> np.ndarray:
    """Pairwise overlap of (n, 4, 2) box corners: (n, n) bool (diagonal True).

    Bounding circles cull the pairs; the separating-axis test runs on the few that are left.
    """
    n = len(boxes)
    out = np.eye(n, dtype=bool)
    centre = boxes.sum(axis=1) / boxes.shape[1]  # the mean, without its Python wrapper
    radius = np.sqrt(((boxes - centre[:, None]) ** 2).sum(axis=2)).max(axis=1)
    iu, ju = _pairs(n)
    dc = centre[iu] - centre[ju]
    d2 = dc[:, 0] ** 2 + dc[:, 1] ** 2
    close = d2 < (radius[iu] + radius[ju]) ** 2
    ii, jj = iu[close], ju[close]
    if len(ii) == 0:
        return out
    a, b = boxes[ii], boxes[jj]  # (p, 4, 2)
    axes = np.concatenate([a[:, 1:3] - a[:, 0:2], b[:, 1:3] - b[:, 0:2]], axis=1)  # (p, 4, 2) edge directions
    pa = np.einsum("pkc,pac->pak", a, axes)
    pb = np.einsum("pkc,pac->pak", b, axes)
    sep = (pa.max(axis=2) < pb.min(axis=2)) | (pb.max(axis=2) < pa.min(axis=2))
    hit = ~sep.any(axis=1)
    out[ii[hit], jj[hit]] = True
    out[jj[hit], ii[hit]] = True
    return out


def _future_clashes(states: np.ndarray, L: np.ndarray, W: np.ndarray, is_vehicle: list[bool]) -> set[int]:
    """Indices of vehicles whose box overlaps another agent's at some step (checked every 0.2 s).

    Of two clashing vehicles the later one (higher index) is reported; a vehicle clashing with a
    pedestrian or object is reported, never the pedestrian.
    """
    n = len(states)
    if n < 2:
        return set()
    iu, ju = _pairs(n)
    r = 0.5 * np.hypot(L, W)
    # coarse cull every 0.8 s: bounding circles grown by the distance covered in 0.4 s
    reach = r + 0.4 * states[:, :, 3].max(axis=1)
    xc = states[:, ::8, :2]
    dc = xc[iu] - xc[ju]
    cand = (dc[..., 0] ** 2 + dc[..., 1] ** 2 < ((reach[iu] + reach[ju]) ** 2)[:, None]).any(axis=1)
    iu, ju = iu[cand], ju[cand]
    if len(iu) == 0:
        return set()
    xy = states[:, ::2, :2]  # (n, 21, 2)
    d = xy[iu] - xy[ju]  # (pairs, 21, 2)
    near = d[..., 0] ** 2 + d[..., 1] ** 2 < ((r[iu] + r[ju]) ** 2)[:, None]
    pp, kk = np.nonzero(near)
    ii, jj = iu[pp], ju[pp]
    if len(ii) == 0:
        return set()
    st = states[:, ::2]
    both = np.concatenate([ii, jj])
    ab = _corners_many(st[both, np.concatenate([kk, kk]), :3], L[both], W[both])  # one call for both boxes
    a, b = ab[: len(ii)], ab[len(ii) :]
    axes = np.concatenate([a[:, 1:3] - a[:, 0:2], b[:, 1:3] - b[:, 0:2]], axis=1)
    pa, pb = np.einsum("pkc,pac->pak", a, axes), np.einsum("pkc,pac->pak", b, axes)
    hit = ~((pa.max(axis=2) < pb.min(axis=2)) | (pb.max(axis=2) < pa.min(axis=2))).any(axis=1)
    out: set[int] = set()
    for i, j in zip(ii[hit].tolist(), jj[hit].tolist(), strict=True):
        if i in out or j in out:
            continue
        if is_vehicle[j]:
            out.add(j)
        elif is_vehicle[i]:
            out.add(i)
    return out


_CORNER_FX = np.array([0.5, 0.5, -0.5, -0.5])[None]
_CORNER_FY = np.array([0.5, -0.5, -0.5, 0.5])[None]


def _corners_many(xyh: np.ndarray, L: np.ndarray, W: np.ndarray) -> np.ndarray:
    """(n, 4, 2) corners of centred boxes."""
    c, s = np.cos(xyh[:, 2])[:, None], np.sin(xyh[:, 2])[:, None]
    fx = _CORNER_FX * L[:, None]
    fy = _CORNER_FY * W[:, None]
    out = np.empty((len(xyh), 4, 2))
    out[:, :, 0] = xyh[:, :1] + c * fx - s * fy
    out[:, :, 1] = xyh[:, 1:2] + s * fx + c * fy
    return out


def _corners(x: float, y: float, h: float, L: float, W: float, rear: float | None = None) -> np.ndarray:
    c, s = np.cos(h), np.sin(h)
    f, r = (0.5 * L, 0.5 * L) if rear is None else (L - rear, rear)
    lx = np.array([f, f, -r, -r])
    ly = np.array([0.5 * W, -0.5 * W, -0.5 * W, 0.5 * W])
    out = np.empty((4, 2))
    out[:, 0] = x + c * lx - s * ly
    out[:, 1] = y + s * lx + c * ly
    return out


def _assemble(ctx: _Ctx, suite: str, seed: int, kind: str) -> Scene:
    rng = ctx.rng
    # phase 1: vehicles that do not follow the human; phase 2: followers of the human
    route = ctx.route
    ego_group = ctx.ego_group
    lead_v = [v for v in ctx.vehs if not (v.group == ego_group and v.s < ctx.s0)]
    foll_v = []
    for x in ctx.vehs:
        if x.group == ego_group and x.s < ctx.s0:
            # a follower of the human: no faster than it and at least 0.8 s behind at t = 0
            x.v = min(x.v, ctx.v0 + 1.0)
            if ctx.s0 - EGO_REAR - (x.s + 0.5 * x.length) >= 3.0 + 0.8 * x.v:
                foll_v.append(x)
    st1 = _simulate(lead_v)
    others = ctx.others
    kinds = [x.kind for x in lead_v] + [o[0] for o in others]
    lens = [x.length for x in lead_v] + [o[1] for o in others]
    wids = [x.width for x in lead_v] + [o[2] for o in others]
    subs = [x.subtype for x in lead_v] + [o[4] for o in others]
    nudge = [False] * len(lead_v) + [o[5] for o in others]
    states = np.concatenate([st1, np.array([o[3] for o in others]).reshape(-1, N_STATES, 4)], axis=0)
    # drop any agent overlapping the ego or an earlier agent at t = 0
    x0, y0, h0 = route.interp(np.array([ctx.s0]))
    ego_box = _corners(float(x0[0]), float(y0[0]), float(h0[0]), EGO_LENGTH, EGO_WIDTH, rear=EGO_REAR)
    init = [states[:, 0, :3]]
    for x in foll_v:
        lat0 = 0.0 if x.lat is None else float(np.ravel(x.lat)[0])
        fx, fy, fh = x.path.interp_offset(np.array([x.s]), lat0)
        init.append(np.array([[fx[0], fy[0], fh[0]]]))
    lw = np.array(list(zip(lens, wids, strict=True)) + [(x.length, x.width) for x in foll_v]).reshape(-1, 2)
    boxes = _corners_many(np.concatenate(init, axis=0), lw[:, 0], lw[:, 1])
    ov = _overlaps(np.concatenate([ego_box[None], boxes], axis=0))
    # greedy: keep box i unless it overlaps the ego or an earlier kept box
    hits: dict[int, list[int]] = {}
    ia, ib = np.nonzero(ov)
    for a, b in zip(ia.tolist(), ib.tolist(), strict=True):
        if a < b:
            hits.setdefault(b, []).append(a)
    kept = {0}
    keep_idx: list[int] = []
    for i in range(len(boxes)):
        if not any(j in kept for j in hits.get(i + 1, ())):
            kept.add(i + 1)
            keep_idx.append(i)
    n_first = len(states)
    foll_v = [foll_v[i - n_first] for i in keep_idx if i >= n_first]
    keep_idx = [i for i in keep_idx if i < n_first]
    kinds, lens, wids, subs, nudge = ([seq[i] for i in keep_idx] for seq in (kinds, lens, wids, subs, nudge))
    states = states[keep_idx]
    # non-reactive agents cannot yield to each other: drop a vehicle that would run into another agent
    clash = _future_clashes(states, np.array(lens), np.array(wids), [k == "vehicle" for k in kinds])
    if clash:
        keep2 = [i for i in range(len(states)) if i not in clash]
        kinds, lens, wids, subs, nudge = ([seq[i] for i in keep2] for seq in (kinds, lens, wids, subs, nudge))
        states = states[keep2]
    res = drive(
        route,
        ctx.limits,
        ctx.s0,
        ctx.v0,
        ctx.style,
        states,
        np.array(lens, dtype=np.float64),
        np.array(wids, dtype=np.float64),
        np.array([k == "pedestrian" for k in kinds], dtype=bool),
        np.array(nudge, dtype=bool),
        ctx.route_lights,
        ctx.room[0],
        ctx.room[1],
    )
    if foll_v:
        st2 = _simulate(foll_v, ego_s=res.s, ego_group=ego_group, ego_s0=ctx.s0)
        states = np.concatenate([states, st2], axis=0)
        for x in foll_v:
            kinds.append(x.kind), lens.append(x.length), wids.append(x.width), subs.append(x.subtype)
    # global placement: a random rigid transform, so that scenes are not axis-aligned
    theta = float(rng.uniform(-np.pi, np.pi))
    tx, ty = float(rng.uniform(-500.0, 500.0)), float(rng.uniform(-500.0, 500.0))
    T = _rot(theta, tx, ty)
    # every 2-D point array goes through one transform (fewer numpy calls), then is split again
    lights_sp = [tl.stop_point for tl in ctx.lights if tl.stop_point is not None]
    pieces = [ln.centerline for ln in ctx.rm.lanes] + [a.exterior for a in ctx.rm.areas]
    pieces += [h for a in ctx.rm.areas for h in a.holes] + [route.xy] + list(ctx.crosswalks)
    pieces += [np.asarray(p, dtype=np.float64).reshape(1, 2) for p in lights_sp]
    flat = T(np.concatenate(pieces, axis=0))
    ends = list(accumulate(len(p) for p in pieces))
    parts = iter([flat[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)])
    lanes = ctx.rm.lanes  # private to this scene: transformed in place
    widths = np.round(np.concatenate([ln.width for ln in lanes]), 6)  # one rounding for all lanes
    w_end = 0
    for ln in lanes:
        ln.centerline = next(parts)
        w_start, w_end = w_end, w_end + len(ln.width)
        ln.width = widths[w_start:w_end]
        if ln.speed_limit is not None:
            ln.speed_limit = round(float(ln.speed_limit), 6)
    ext = [next(parts) for _ in ctx.rm.areas]
    holes = [[next(parts) for _ in a.holes] for a in ctx.rm.areas]
    areas = [DrivableArea(kind=a.kind, exterior=e, holes=h) for a, e, h in zip(ctx.rm.areas, ext, holes, strict=True)]
    route_world = next(parts)
    crosswalks = [next(parts) for _ in ctx.crosswalks]
    lights = []
    for tl in ctx.lights:
        sp = None if tl.stop_point is None else next(parts)[0]
        lights.append(TrafficLight(lane_id=tl.lane_id, states=tl.states.copy(), stop_point=sp))
    # agents, past poses (padded to 4 columns) and human states in one transform; speeds pass through
    n_ag, n_past = len(states) * N_STATES, len(res.past_poses)
    past4 = np.zeros((n_past, 4))
    past4[:, :3] = res.past_poses
    world = T(np.concatenate([states.reshape(-1, 4), past4, res.states], axis=0))
    all_states = world[:n_ag].reshape(len(states), N_STATES, 4)
    valid = np.ones((len(states), N_STATES), dtype=bool)
    agents = [
        Agent(
            id=i + 1,
            kind=kinds[i],
            length=round(lens[i], 6),
            width=round(wids[i], 6),
            states=all_states[i],
            valid=valid[i],
            subtype=subs[i],
        )
        for i in range(len(states))
    ]
    past = world[n_ag : n_ag + n_past, :3].copy()
    human = world[n_ag + n_past :]
    ego = EgoState(
        pose=past[-1].copy(),
        speed=round(float(ctx.v0), 6),
        acceleration=round(res.acceleration, 6),
        yaw_rate=round(res.yaw_rate, 6),
        past_poses=past,
    )
    heading_change = _route_turn(route, ctx.s0)
    command = "left" if heading_change > 0.45 else "right" if heading_change < -0.45 else "straight"
    meta = {"suite": suite, "seed": int(seed), "style": ctx.style.to_dict(), "nudge": round(res.nudge, 6)}
    meta.update(ctx.meta)
    return Scene(
        scene_id=f"{suite}/{int(seed):06d}",
        lanes=lanes,
        drivable_areas=areas,
        ego=ego,
        agents=agents,
        route_lane_ids=list(ctx.route_ids),
        route_centerline=route_world,
        command=command,
        human_states=human,
        traffic_lights=lights,
        crosswalks=crosswalks,
        scene_type=kind,
        metadata=meta,
    )


def _route_turn(route: Polyline, s0: float) -> float:
    """Heading change of the route over the 60 m ahead of the ego (rad, left positive)."""
    if len(route.s) == 2:
        return 0.0  # one straight segment: the same heading everywhere
    h = np.interp([s0, min(s0 + 60.0, route.length)], route.s, route.heading)
    return float(h[1] - h[0])
