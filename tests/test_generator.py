"""Scene generator and rule-based human driver: determinism, splits, shares, plausibility, human scores."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import shapely
from rtw_drive import Scene
from rtw_drive.scenes.driver import DriverStyle, drive
from rtw_drive.scenes.generator import SCENE_SHARES, SCENE_TYPES, SUITES, make_scene, make_scenes, suite_seeds
from rtw_drive.scenes.roads import Polyline, build_intersection, build_merge, build_road, hermite_connector
from rtw_drive.scenes.scene import DT, LIGHT_GREEN, LIGHT_RED, N_STATES
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR, EGO_WIDTH
from shapely.geometry import Polygon

N_SAMPLE = 160


@pytest.fixture(scope="module")
def train_sample() -> list[Scene]:
    return make_scenes("train", suite_seeds("train")[:N_SAMPLE])


@pytest.fixture(scope="module")
def navtest_sample() -> list[Scene]:
    return make_scenes("navtest", suite_seeds("navtest")[:N_SAMPLE])


def _box(x: float, y: float, h: float, front: float, rear: float, width: float) -> Polygon:
    c, s = np.cos(h), np.sin(h)
    loc = np.array([[front, width / 2], [front, -width / 2], [-rear, -width / 2], [-rear, width / 2]])
    return Polygon(np.stack([x + c * loc[:, 0] - s * loc[:, 1], y + s * loc[:, 0] + c * loc[:, 1]], axis=1))


def _ego_box(state: np.ndarray) -> Polygon:
    return _box(state[0], state[1], state[2], EGO_FRONT, EGO_REAR, EGO_WIDTH)


def _agent_box(agent, k: int) -> Polygon:
    x, y, h, _ = agent.states[k]
    return _box(x, y, h, agent.length / 2, agent.length / 2, agent.width)


# ---------------------------------------------------------------------------------------------- splits


def test_suites_and_seed_lists():
    assert SUITES == {"train": 4096, "navtest": 1024, "navhard": 512}
    lists = {s: suite_seeds(s) for s in SUITES}
    for suite, seeds in lists.items():
        assert len(seeds) == SUITES[suite]
        assert seeds.dtype == np.int64
        assert len(np.unique(seeds)) == len(seeds)
    names = list(lists)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not np.intersect1d(lists[a], lists[b]).size, (a, b)


@pytest.mark.parametrize("fn", [lambda: suite_seeds("nope"), lambda: make_scenes("nope", [0]), lambda: make_scene("val", 1)])
def test_unknown_suite_lists_the_suites(fn):
    with pytest.raises(ValueError, match=r"train.*navtest.*navhard"):
        fn()


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True])
def test_bad_seed(seed):
    with pytest.raises(ValueError, match="seed"):
        make_scene("train", seed)


def test_scene_ids_and_metadata():
    scenes = make_scenes("navtest", [10_123, 10_000])
    assert [s.scene_id for s in scenes] == ["navtest/010123", "navtest/010000"]
    for s in scenes:
        assert s.metadata["suite"] == "navtest"
        assert s.scene_type in SCENE_TYPES
        assert set(s.metadata["style"]) >= {"speed_factor", "time_headway", "comfort_decel", "max_accel"}


# ---------------------------------------------------------------------------------------------- determinism


def test_same_suite_and_seed_give_identical_scenes():
    seeds = [3, 17, 255, 1024]
    a = [json.dumps(s.to_dict(), sort_keys=True) for s in make_scenes("train", seeds)]
    b = [json.dumps(s.to_dict(), sort_keys=True) for s in make_scenes("train", seeds[::-1])][::-1]
    assert a == b  # independent of batch order and of what was generated before
    assert json.dumps(make_scene("train", 17).to_dict(), sort_keys=True) == a[1]
    # the suite is part of the seed: the same number in another suite is another scene
    assert json.dumps(make_scene("navtest", 17).to_dict(), sort_keys=True) != a[1]


def test_identical_in_a_fresh_process():
    """No dependence on hash randomisation or process state: a fresh interpreter builds the same bytes."""
    code = (
        "import hashlib, json; from rtw_drive.scenes.generator import make_scenes; "
        "print(hashlib.sha256(json.dumps([s.to_dict() for s in make_scenes('navhard', [20000, 20001, 20002])], "
        "sort_keys=True).encode()).hexdigest())"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.strip()
    here = [s.to_dict() for s in make_scenes("navhard", [20000, 20001, 20002])]
    assert out == hashlib.sha256(json.dumps(here, sort_keys=True).encode()).hexdigest()


def test_json_round_trip(navtest_sample):
    for scene in navtest_sample[:40]:
        d = scene.to_dict()
        back = Scene.from_json(scene.to_json())
        assert back.to_dict() == json.loads(json.dumps(d))


def test_scenes_validate(train_sample, navtest_sample):
    for scene in train_sample + navtest_sample:
        scene.validate()
        Scene.from_dict(json.loads(scene.to_json()))  # full field validation
        assert scene.human_states.shape == (N_STATES, 4)
        assert scene.ego.past_poses.shape == (16, 3)
        assert np.allclose(scene.ego.past_poses[-1], scene.ego.pose)
        assert np.allclose(scene.human_states[0, :3], scene.ego.pose, atol=1e-5)
        assert scene.command in ("left", "straight", "right")


# ---------------------------------------------------------------------------------------------- scene types


def _check_shares(scenes: list[Scene], shares: dict[str, float]) -> None:
    n = len(scenes)
    counts = {k: 0 for k in shares}
    for s in scenes:
        counts[s.scene_type] += 1
    for kind, p in shares.items():
        if p == 0:
            assert counts[kind] == 0, kind
            continue
        sigma = np.sqrt(n * p * (1 - p))
        assert counts[kind] > 0, kind
        assert abs(counts[kind] - n * p) < 4.5 * sigma + 1, (kind, counts[kind], n * p)


def test_scene_type_shares(train_sample, navtest_sample):
    _check_shares(train_sample + navtest_sample, SCENE_SHARES["standard"])
    for shares in SCENE_SHARES.values():
        assert abs(sum(shares.values()) - 1.0) < 1e-9


def test_navhard_shares_and_density():
    hard = make_scenes("navhard", suite_seeds("navhard")[:200])
    _check_shares(hard, SCENE_SHARES["hard"])
    std = make_scenes("navtest", suite_seeds("navtest")[:200])
    left_hard = sum(s.scene_type == "intersection_left" for s in hard) / len(hard)
    left_std = sum(s.scene_type == "intersection_left" for s in std) / len(std)
    assert left_hard > left_std  # more unprotected turns
    hw_hard = np.mean([s.metadata["style"]["time_headway"] for s in hard])
    hw_std = np.mean([s.metadata["style"]["time_headway"] for s in std])
    assert hw_hard < hw_std  # tighter gaps


def test_commands_follow_the_route(navtest_sample):
    for s in navtest_sample:
        if s.scene_type == "intersection_left":
            assert s.command == "left"
        elif s.scene_type == "intersection_right":
            assert s.command == "right"
        elif s.scene_type.startswith("intersection"):
            assert s.command == "straight"


def test_intersections_have_lights_and_connectors(navtest_sample):
    inter = [s for s in navtest_sample if s.scene_type.startswith("intersection")]
    assert inter
    for s in inter:
        kinds = {a.kind for a in s.drivable_areas}
        assert kinds == {"road", "intersection"}
        conn = {ln.id for ln in s.lanes if ln.is_connector}
        assert {t.lane_id for t in s.traffic_lights} == conn
        assert any(lid in conn for lid in s.route_lane_ids)
        assert len(s.crosswalks) == 4
    changing = [s for s in inter if any(len(np.unique(t.states)) > 1 for t in s.traffic_lights)]
    assert changing  # lights change state within the 4 s in some scenes
    states = {int(v) for s in inter for t in s.traffic_lights for v in t.states}
    assert {0, 1, 2} <= states


# ---------------------------------------------------------------------------------------------- realism


def test_map_ranges(train_sample):
    for s in train_sample:
        for lane in s.lanes:
            assert np.all((lane.width >= 3.0 - 1e-6) & (lane.width <= 3.75 + 1e-6))
            kmh = lane.speed_limit * 3.6
            assert 30.0 - 1e-3 <= kmh <= 120.0 + 1e-3
            assert round(kmh) in (30, 40, 50, 60, 80, 100, 120)


def test_agents_plausible(train_sample, navtest_sample):
    for s in train_sample + navtest_sample:
        ego0 = _ego_box(s.human_states[0])
        boxes = []
        for a in s.agents:
            st = a.states
            assert np.all(st[:, 3] >= 0.0)
            if a.kind == "vehicle":
                assert np.all(st[:, 3] <= 40.0)
                assert 3.5 <= a.length <= 12.5 and 1.6 <= a.width <= 2.6
            if a.kind == "pedestrian":
                moving = st[:, 3] > 0
                assert np.all((st[moving, 3] >= 1.0 - 1e-9) & (st[moving, 3] <= 1.6 + 1e-9))
                assert a.length < 0.8 and a.width < 0.8
            if a.kind == "static":
                assert np.all(st[:, 3] == 0.0) and a.subtype in ("cone", "barrier", "sign", "generic")
            # kinematic consistency: displacement per step matches the stored speeds
            step = np.hypot(*np.diff(st[:, :2], axis=0).T)
            lo, hi = np.minimum(st[:-1, 3], st[1:, 3]) * DT, np.maximum(st[:-1, 3], st[1:, 3]) * DT
            tol = 0.02 + 0.02 * hi
            assert np.all((step >= lo - tol) & (step <= hi + tol)), (s.scene_id, a.id)
            box = _agent_box(a, 0)
            assert not box.intersects(ego0), (s.scene_id, a.id)
            boxes.append(box)
        tree = shapely.STRtree(boxes)
        for i, b in enumerate(boxes):
            hits = [j for j in tree.query(b) if j != i and boxes[j].intersects(b)]
            assert not hits, (s.scene_id, s.agents[i].id, [s.agents[j].id for j in hits])


def test_agents_do_not_run_into_each_other(navtest_sample):
    """Non-reactive agents never yield, so the generator keeps them apart over the whole horizon."""
    for s in navtest_sample:
        for k in range(0, N_STATES, 4):
            boxes = [_agent_box(a, k) for a in s.agents]
            tree = shapely.STRtree(boxes)
            for i, b in enumerate(boxes):
                for j in tree.query(b):
                    if j <= i or not boxes[j].intersects(b):
                        continue
                    kinds = {s.agents[i].kind, s.agents[j].kind}
                    assert kinds == {"pedestrian"}, (s.scene_id, k, s.agents[i].id, s.agents[j].id)


def test_agents_stop_at_red_lights(navtest_sample):
    checked = 0
    for s in navtest_sample:
        red_conn = {t.lane_id: t for t in s.traffic_lights if np.all(t.states == LIGHT_RED)}
        if not red_conn:
            continue
        lanes = s.lane_by_id
        for a in s.agents:
            if a.kind != "vehicle":
                continue
            for t in red_conn.values():
                # the front bumper never passes a red stop line it was behind (with room to stop) at t = 0
                cl = lanes[t.lane_id].centerline
                u = (cl[1] - cl[0]) / np.linalg.norm(cl[1] - cl[0])
                rel0 = (a.states[0, :2] - t.stop_point) @ u + a.length / 2
                off = a.states[0, :2] - t.stop_point
                lateral = abs(u[0] * off[1] - u[1] * off[0])
                aligned = np.cos(a.states[0, 2] - np.arctan2(u[1], u[0])) > 0.99
                if not aligned or lateral > 1.0 or rel0 > -1.0 or a.states[0, 3] ** 2 > 2 * 3.0 * -rel0:
                    continue
                rel = (a.states[:, :2] - t.stop_point) @ u + a.length / 2
                assert rel.max() < 1.0, (s.scene_id, a.id)
                checked += 1
    assert checked > 0


def test_ego_history_consistent(navtest_sample):
    for s in navtest_sample:
        past = s.ego.past_poses
        d = np.hypot(*np.diff(past[:, :2], axis=0).T) / DT
        # the speed over the last past step matches the initial speed less half a step of acceleration
        assert abs(d[-1] - (s.ego.speed - 0.05 * s.ego.acceleration)) < 0.05, s.scene_id
        assert np.all(np.diff(d) * 0 == 0)
        yaw = np.diff(np.unwrap(past[:, 2])) / DT
        assert abs(yaw[-1] - s.ego.yaw_rate) < 0.08, s.scene_id


# ---------------------------------------------------------------------------------------------- human driver


def _human_comfort_ok(scene: Scene) -> bool:
    from rtw_drive.scoring.metrics.comfort import comfort

    hs = scene.human_states
    acc = np.gradient(hs[:, 3], DT)
    yaw = np.gradient(np.unwrap(hs[:, 2]), DT)
    return bool(comfort(acc[None], (hs[:, 3] * yaw)[None], hs[None, :, 2])[0] == 1.0)


def test_human_comfort(train_sample, navtest_sample):
    scenes = train_sample + navtest_sample
    ok = np.array([_human_comfort_ok(s) for s in scenes])
    assert ok.mean() >= 0.95, [s.scene_id for s, o in zip(scenes, ok, strict=True) if not o][:10]
    for s in scenes:
        hs = s.human_states
        acc = np.diff(hs[:, 3]) / DT
        assert acc.min() > -4.05 and acc.max() < 2.40, s.scene_id
        assert np.all(hs[:, 3] >= 0.0)


def _corner_array(states: np.ndarray, front: np.ndarray, rear: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(..., 4, 2) box corners for (..., >=3) poses, with per-box front / rear overhang and width."""
    c, s = np.cos(states[..., 2])[..., None], np.sin(states[..., 2])[..., None]
    lx = np.stack([front, front, -rear, -rear], axis=-1)
    ly = np.stack([width / 2, -width / 2, -width / 2, width / 2], axis=-1)
    return np.stack([states[..., :1] + c * lx - s * ly, states[..., 1:2] + s * lx + c * ly], axis=-1)


def test_human_no_collision_and_on_road(train_sample, navtest_sample):
    """Direct geometric check (no tracking): the human footprint stays on the drivable area and does not
    run its front into any agent (contacts from behind or the side by non-reactive agents excepted)."""
    scenes = train_sample + navtest_sample
    bad_dac, bad_nc = [], []
    one = np.ones(N_STATES)
    for s in scenes:
        drivable = shapely.union_all([Polygon(a.exterior) for a in s.drivable_areas]).buffer(1e-6)
        hs = s.human_states
        corners = _corner_array(hs, EGO_FRONT * one, EGO_REAR * one, EGO_WIDTH * one)
        if not shapely.contains_xy(drivable, corners[..., 0].ravel(), corners[..., 1].ravel()).all():
            bad_dac.append(s.scene_id)
        if not s.agents:
            continue
        # the front 0.5 m of the ego box, at the steps where the ego moves
        front = shapely.polygons(_corner_array(hs, EGO_FRONT * one, (0.5 - EGO_FRONT) * one, EGO_WIDTH * one))
        st = np.stack([a.states for a in s.agents])
        half = np.array([a.length / 2 for a in s.agents])[:, None] * one
        wid = np.array([a.width for a in s.agents])[:, None] * one
        boxes = shapely.polygons(_corner_array(st, half, half, wid))  # (n, 41)
        hit = shapely.intersects(front[None, :], boxes) & (hs[None, :, 3] > 0.05)
        initial = shapely.intersects(shapely.polygons(corners[0]), boxes[:, 0])
        if (hit[~initial]).any():
            bad_nc.append(s.scene_id)
    assert len(bad_dac) <= 0.01 * len(scenes), bad_dac
    assert len(bad_nc) <= 0.01 * len(scenes), bad_nc


def test_human_scores_nc_dac(navtest_sample):
    """NC = DAC = 1 for the human plan (tracked) on at least 99% of a sample, with the batched scorer."""
    scoring = pytest.importorskip("rtw_drive.scoring")
    scenes = navtest_sample[:100] + make_scenes("train", suite_seeds("train")[N_SAMPLE : N_SAMPLE + 50])
    plans = np.stack([s.human_plan for s in scenes])[:, None]
    out = scoring.score(scenes, plans)
    ok = (out["nc"][:, 0] == 1.0) & (out["dac"][:, 0] == 1.0)
    assert ok.mean() >= 0.99, [s.scene_id for s, o in zip(scenes, ok, strict=True) if not o]
    assert np.mean(out["pdms"]) > 0.85


def _straight_route(length: float = 300.0) -> Polyline:
    return Polyline(np.array([[0.0, 0.0], [length, 0.0]]))


STYLE = DriverStyle(1.0, 1.5, 2.0, 1.5, 2.0, 2.0, 2.0, 3.0, 0.5)


def _run(agents: np.ndarray, lengths, widths, **kw):
    n = len(agents)
    return drive(
        _straight_route(),
        np.full(2, 13.9),
        30.0,
        kw.pop("v0", 12.0),
        STYLE,
        agents.reshape(n, N_STATES, 4),
        np.asarray(lengths, dtype=float),
        np.asarray(widths, dtype=float),
        np.asarray(kw.pop("ped", [False] * n)),
        np.asarray(kw.pop("nudge", [False] * n)),
        **kw,
    )


def _still(x: float, y: float, h: float = 0.0) -> np.ndarray:
    st = np.zeros((N_STATES, 4))
    st[:] = (x, y, h, 0.0)
    return st


def test_driver_stops_behind_a_stopped_car():
    res = _run(_still(100.0, 0.0)[None], [4.5], [1.8])
    front = res.states[:, 0] + EGO_FRONT
    assert front.max() < 100.0 - 2.25 - 0.5
    assert res.states[-1, 3] < res.states[0, 3]
    assert np.all(np.diff(res.states[:, 3]) / DT > -4.05)


def test_driver_stops_at_red_and_goes_at_green():
    red = np.full(N_STATES, LIGHT_RED)
    res = _run(np.zeros((0, N_STATES, 4)), [], [], lights=[(75.0, red)])
    assert res.states[:, 0].max() + EGO_FRONT < 75.0
    green = np.full(N_STATES, LIGHT_GREEN)
    res2 = _run(np.zeros((0, N_STATES, 4)), [], [], lights=[(75.0, green)])
    assert res2.states[-1, 0] + EGO_FRONT > 75.0


def test_driver_yields_to_a_crossing_pedestrian():
    t = np.arange(N_STATES) * DT
    ped = np.zeros((N_STATES, 4))
    ped[:, 0], ped[:, 1], ped[:, 2], ped[:, 3] = 80.0, -5.0 + 1.3 * t, np.pi / 2, 1.3
    res = _run(ped[None], [0.5], [0.6], ped=[True])
    for k in range(N_STATES):
        assert not _ego_box(res.states[k]).intersects(_box(80.0, ped[k, 1], np.pi / 2, 0.25, 0.25, 0.6))
    assert res.states[-1, 0] + EGO_FRONT < 80.0


def test_driver_nudges_around_a_parked_car():
    # a parked car 0.6 m into the lane on the right; the lane leaves room to the left
    car = _still(70.0, -1.75 - 0.9 + 0.6)
    res = _run(car[None], [4.5], [1.8], nudge=[True], room_left=1.0, v0=8.0)
    assert res.nudge > 0.3
    box = _box(70.0, car[0, 1], 0.0, 2.25, 2.25, 1.8)
    for k in range(N_STATES):
        assert not _ego_box(res.states[k]).intersects(box)
    assert res.states[-1, 0] > 70.0  # it passed without stopping
    # without room it stays in lane and stops behind
    res2 = _run(car[None], [4.5], [1.8], nudge=[True], room_left=0.0, v0=8.0)
    assert abs(res2.nudge) < 1e-9 and res2.states[:, 0].max() + EGO_FRONT < 70.0 - 2.25


def test_driver_style_changes_the_demonstration():
    lead = np.zeros((N_STATES, 4))
    lead[:, 0], lead[:, 3] = 60.0 + 10.0 * np.arange(N_STATES) * DT, 10.0
    calm = _run(lead[None], [4.5], [1.8])
    eager = drive(_straight_route(), np.full(2, 13.9), 30.0, 12.0, DriverStyle(1.08, 0.9, 2.0, 1.8, 2.5, 2.5, 2.5, 2.0, 0.4),
                  lead[None], np.array([4.5]), np.array([1.8]), np.array([False]), np.array([False]))  # fmt: skip
    assert eager.states[-1, 0] > calm.states[-1, 0]


# ---------------------------------------------------------------------------------------------- roads


def test_road_builders_geometry():
    rm = build_road(3, 3.5, 13.9, 200.0, curvature=1 / 300.0, n_opposite=1)
    assert len(rm.lanes) == 4 and rm.areas[0].kind == "road"
    area = Polygon(rm.areas[0].exterior)
    assert area.is_valid
    for lane in rm.lanes:
        assert area.buffer(1e-6).contains(shapely.LineString(lane.centerline))
    inter = build_intersection(2, 3.25, 13.9, 10.0, 60.0)
    union = shapely.union_all([Polygon(a.exterior) for a in inter.areas]).buffer(1e-6)
    assert union.is_valid
    for lane in inter.lanes:
        assert union.contains(shapely.LineString(lane.centerline)), lane.id
    merge = build_merge(2, 3.5, 27.8, 300.0, 100.0, 60.0)
    ramp = merge.lane(merge.info["ramp"])
    assert ramp.successors == [merge.info["lanes"][0]]
    xy = hermite_connector(np.zeros(2), np.pi / 2, np.array([10.0, 10.0]), 0.0, n=30)
    p = Polyline(xy)
    assert abs(p.curvature[0]) < 0.05 and abs(p.curvature[-1]) < 0.05  # curvature ramps from zero


def test_polyline_project_and_interp():
    p = Polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]))
    s, d, _ = p.project(np.array([[5.0, 1.0], [11.0, 5.0], [-3.0, -1.0]]))
    assert np.allclose(s, [5.0, 15.0, -3.0]) and np.allclose(d, [1.0, -1.0, -1.0])
    x, y, _ = p.interp(np.array([5.0, 15.0, 25.0]))
    assert np.allclose(x, [5.0, 10.0, 10.0]) and np.allclose(y, [0.0, 5.0, 15.0])


def test_polyline_single_segment_matches_the_general_path():
    # a straight 2-point polyline takes a scalar fast path: same results as the same line split in two
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=2) * 50, rng.normal(size=2) * 50
    one, two = Polyline(np.stack([a, b])), Polyline(np.stack([a, 0.5 * (a + b), b]))
    pts = rng.normal(size=(50, 2)) * 80
    for got, want in zip(one.project(pts), two.project(pts), strict=True):
        assert np.allclose(got, want, atol=1e-9)
    assert one.length == pytest.approx(two.length) and np.allclose(one.curvature, 0.0)
    assert np.allclose(
        one.offset(1.5), np.stack([one.xy[0], one.xy[-1]]) + 1.5 * np.array([-one._seg_dir[0, 1], one._seg_dir[0, 0]])
    )


def test_fast_helpers_equal_numpy():
    # the generator's replacements of np.gradient and of a sliding-window minimum give identical values
    from rtw_drive.scenes.driver import _window_min
    from rtw_drive.scenes.roads import _gradient

    rng = np.random.default_rng(1)
    for n in (2, 3, 17, 41):
        f, x = rng.normal(size=n) * 10, np.cumsum(rng.random(n) + 0.1)
        assert np.array_equal(_gradient(f, x), np.gradient(f, x))
        assert np.array_equal(_gradient(f, 0.1), np.gradient(f, 0.1))
        assert np.array_equal(_gradient(f, 4.0 * np.arange(n)), np.gradient(f, 4.0 * np.arange(n)))
    occ = rng.normal(size=(6, N_STATES))
    occ[occ < 0.3] = np.inf
    for width in (1, 2, 5, 21, 31, 41, 50):
        padded = np.concatenate([occ, np.full((6, width - 1), np.inf)], axis=1)
        ref = np.lib.stride_tricks.sliding_window_view(padded, width, axis=1).min(axis=2)
        assert np.array_equal(_window_min(occ, width), ref)
