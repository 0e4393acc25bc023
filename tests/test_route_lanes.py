"""The on-route lanes option ``route_lanes`` (docs/scoring.md section 3): "roadblocks" (the default, NAVSIM's
rule: the followed lanes, the same-direction lanes beside them and the connectors joining such lanes) and
"listed" (``scene.route_lane_ids`` only), in both scorers: DDC, TLC and PDM-Closed's starting lane and red
obstacles read the same set; the option is validated and threaded through every entry point.
"""

import numpy as np
import pytest
import rtw_drive
from rtw_drive.scenes.scene import LIGHT_RED, Lane, TrafficLight
from rtw_drive.scoring import (
    ROUTE_LANES,
    Scorer,
    get_cache,
    human_filter_input,
    on_route_lane_ids,
    reference_trajectory,
    score,
    score_flat,
    score_human,
    score_states,
)
from rtw_drive.scoring import pdm_closed as fast_pdm
from rtw_drive.scoring import reference as ref
from rtw_drive.scoring.reference.map import SceneMap
from rtw_drive.scoring.reference.observation import forecast_observation
from rtw_drive.testing import constant_velocity_plan, lane_change_plan, straight_road

WIDTH = 3.5


def _score(scene, plans, implementation, route_lanes):
    """Per plan a dict of floats from the fast scorer or the reference, with ``route_lanes``."""
    plans = np.asarray(plans, dtype=np.float64)
    if implementation == "fast":
        out = score(scene, plans, route_lanes=route_lanes)
        return [{k: float(v[g]) for k, v in out.items()} for g in range(len(plans))]
    return ref.reference_score_batch(scene, plans, route_lanes=route_lanes)


@pytest.fixture(params=["fast", "reference"])
def impl(request) -> str:
    return request.param


def three_lanes(ego_lane: int = 1):
    """Three lanes running +x (ids 1, 2, 3, right to left) and one oncoming lane (id 4) on the left; the route
    follows lane ``ego_lane + 1``; 1 m shoulders, so that a tracked lane change into lane 1 stays on the road."""
    return straight_road(n_lanes=3, n_oncoming=1, ego_lane=ego_lane, ego_speed=10.0, shoulder=1.0)


def split_road(ego_lateral: float = 0.0, slow_lane: float | None = None):
    """Two lanes running +x in three sections: lanes 1 (route) and 2 beside it up to x = 50 m, connectors 3
    (route) and 4 up to 60 m, lanes 5 (route) and 6 to 120 m; connector 4 (beside the route) is red throughout.
    ``slow_lane``: the speed limit of lane 2 (the others 15 m/s)."""
    scene = straight_road(n_lanes=2, length=120.0, ego_lateral=ego_lateral, ego_speed=10.0)

    def lane(i, x0, x1, y, limit=15.0, **kw):
        return Lane(id=i, centerline=np.array([[x0, y], [x1, y]]), width=np.full(2, WIDTH), speed_limit=limit, **kw)

    scene.lanes = [
        lane(1, 0.0, 50.0, 0.0, successors=[3], left_neighbor=2),
        lane(2, 0.0, 50.0, WIDTH, slow_lane or 15.0, successors=[4], right_neighbor=1),
        lane(3, 50.0, 60.0, 0.0, predecessors=[1], successors=[5], is_connector=True),
        lane(4, 50.0, 60.0, WIDTH, predecessors=[2], successors=[6], is_connector=True),
        lane(5, 60.0, 120.0, 0.0, predecessors=[3], left_neighbor=6),
        lane(6, 60.0, 120.0, WIDTH, predecessors=[4], right_neighbor=5),
    ]
    scene.route_lane_ids = [1, 3, 5]
    scene.traffic_lights = [TrafficLight(lane_id=4, states=np.full(41, LIGHT_RED))]
    scene.validate()
    return scene


# ------------------------------------------------------------------------------------------------ the lane sets
def test_lane_sets():
    scene = three_lanes()
    assert ROUTE_LANES == ("roadblocks", "listed")
    for implementation in (on_route_lane_ids, ref.on_route_lane_ids):
        assert list(implementation(scene)) == [2, 1, 3]  # the route's lane first, then the scene order
        assert list(implementation(scene, "listed")) == [2]
        # the connector joining two lanes of the set counts; the one beside it starts outside the route's road
        assert list(implementation(split_road())) == [1, 3, 5, 2, 4, 6]
        assert list(implementation(split_road(), "listed")) == [1, 3, 5]


def test_an_opposite_lane_linked_as_neighbour_stays_off_route():
    # a map that links the oncoming lane as a neighbour: the heading guard keeps it out of the set
    scene = three_lanes(ego_lane=2)
    scene.lane_by_id[3].left_neighbor = 4
    for implementation in (on_route_lane_ids, ref.on_route_lane_ids):
        assert list(implementation(scene)) == [3, 1, 2]


# ------------------------------------------------------------------------------------------------ DDC
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_lane_change_into_a_same_direction_lane(impl, side):
    # 10 m/s, the centre leaves the route's lane about 1 s in and stays beside it for about 3 s (30 m)
    scene = three_lanes()
    plan = lane_change_plan(10.0, side * WIDTH, duration=2.0)
    (wide,), (listed,) = (_score(scene, plan[None], impl, r) for r in ROUTE_LANES)
    assert wide["ddc"] == wide["ddc_v1_1"] == 1.0 and wide["epdms"] > 0.5
    assert listed["ddc"] < 1.0 and listed["ddc_v1_1"] < 1.0
    assert listed["epdms_unfiltered"] < wide["epdms_unfiltered"]
    for key in ("nc", "dac", "ttc", "comfort", "lk", "progress"):  # what does not read the on-route lanes
        assert wide[key] == listed[key], key


@pytest.mark.parametrize("mislinked", [False, True])
def test_lane_change_into_the_oncoming_lane(impl, mislinked):
    scene = three_lanes(ego_lane=2)
    if mislinked:
        scene.lane_by_id[3].left_neighbor = 4
    plan = lane_change_plan(10.0, WIDTH, duration=2.0)
    for route_lanes in ROUTE_LANES:
        (m,) = _score(scene, plan[None], impl, route_lanes)
        assert m["ddc"] < 1.0 and m["ddc_v1_1"] < 1.0, route_lanes
    (stay,) = _score(scene, constant_velocity_plan(10.0)[None], impl, "roadblocks")
    assert stay["ddc"] == 1.0


# ------------------------------------------------------------------------------------------------ TLC, PDM-Closed
def test_red_connector_beside_the_route(impl):
    scene = split_road()
    change = lane_change_plan(10.0, WIDTH, duration=2.0)  # into lane 2, then through the red connector 4
    stay = constant_velocity_plan(10.0)
    wide = _score(scene, np.stack([change, stay]), impl, "roadblocks")
    listed = _score(scene, np.stack([change, stay]), impl, "listed")
    assert wide[0]["tlc"] == 0.0 and listed[0]["tlc"] == 1.0
    assert wide[0]["ddc"] == 1.0 and listed[0]["ddc"] < 1.0
    assert wide[1]["tlc"] == listed[1]["tlc"] == 1.0


def test_pdm_closed_red_obstacles_follow_the_option():
    scene = split_road()
    assert fast_pdm.build_forecast(scene).red_lane_ids == (4,)
    assert fast_pdm.build_forecast(scene, "listed").red_lane_ids == ()
    keys = {r: set(forecast_observation(scene, SceneMap(scene, r)).objects) for r in ROUTE_LANES}
    assert "red_light:4" in keys["roadblocks"] and "red_light:4" not in keys["listed"]


def test_pdm_closed_starting_lane_follows_the_option():
    # the rear axle lies in lane 2 (beside the route, 8 m/s): on route only under "roadblocks"; otherwise the
    # route's lane nearest the footprint, lane 1 (15 m/s)
    scene = split_road(ego_lateral=WIDTH, slow_lane=8.0)
    expected = {"roadblocks": (2, 8.0), "listed": (1, 15.0)}
    for route_lanes, (lane, limit) in expected.items():
        assert fast_pdm.starting_lane(scene, route_lanes).id == lane
        mine = reference_trajectory(scene, route_lanes=route_lanes)
        assert (mine.starting_lane, mine.speed_limit) == (lane, limit)
        theirs = ref.pdm_closed(scene, "pdms", route_lanes=route_lanes)
        assert (theirs.starting_lane, theirs.speed_limit) == (lane, limit)
        np.testing.assert_allclose(mine.proposals, theirs.proposals, atol=1e-6)
    plan = scene.human_plan[None]
    for route_lanes in ROUTE_LANES:
        (fast,), (slow,) = (_score(scene, plan, i, route_lanes) for i in ("fast", "reference"))
        assert fast["ep"] == pytest.approx(slow["ep"], abs=1e-9)
        assert fast["ep_epdms"] == pytest.approx(slow["ep_epdms"], abs=1e-9)


# ------------------------------------------------------------------------------------------------ the option
def test_every_entry_point_takes_the_option():
    scene = three_lanes()
    plans = np.stack([lane_change_plan(10.0, WIDTH, duration=2.0), constant_velocity_plan(10.0)])
    listed = score([scene], plans[None], route_lanes="listed")
    assert listed["ddc"][0, 0] < 1.0 and score([scene], plans[None])["ddc"][0, 0] == 1.0
    flat = score_flat([scene], plans, np.zeros(2, dtype=np.int64), route_lanes="listed")
    np.testing.assert_array_equal(flat["epdms"], listed["epdms"][0])
    scorer = Scorer(route_lanes="listed")
    assert scorer.prepare([scene]) >= 0.0 and scorer.prepare([scene]) == 0.0
    np.testing.assert_array_equal(scorer.score([scene], plans[None])["epdms"], listed["epdms"])
    np.testing.assert_array_equal(scorer.score_flat([scene], plans, np.zeros(2, dtype=np.int64))["ddc"], flat["ddc"])
    states = rtw_drive.scoring.track_plans(scene, plans)
    by_states = score_states([scene], states, np.zeros(2, dtype=np.int64), route_lanes="listed")
    np.testing.assert_array_equal(by_states["ddc"], flat["ddc"])
    assert score_states([scene], states, np.zeros(2, dtype=np.int64))["ddc"][0] == 1.0
    # the human drives the route: the same under both values, through both functions
    for route_lanes in ROUTE_LANES:
        assert score_human([scene], route_lanes=route_lanes)["ddc"][0] == 1.0
        assert scorer.human([scene])["ddc"][0] == 1.0
        assert human_filter_input([scene], route_lanes=route_lanes)["ddc"][0] == 1.0
        assert ref.reference_score_human(scene, route_lanes=route_lanes)["ddc"] == 1.0
    m = ref.reference_score(scene, plans[0], route_lanes="listed")
    assert m["ddc"] == listed["ddc"][0, 0]
    assert ref.reference_score_states(scene, states[0, :, :4], route_lanes="listed")["ddc"] == by_states["ddc"][0]


def test_ray_scorer_forwards_the_option():
    from rtw_drive.distributed import _score_flat_options

    assert {"route_lanes", "navsim_compat"} <= _score_flat_options()


def test_one_cache_per_value_sharing_the_map():
    scene = three_lanes()
    wide, listed = get_cache(scene), get_cache(scene, "listed")
    assert get_cache(scene) is wide and get_cache(scene, "roadblocks") is wide
    assert (wide.route_lanes, listed.route_lanes) == ("roadblocks", "listed")
    assert wide.route_ids == (2, 1, 3) and listed.route_ids == (2,)
    assert listed.agent_xyhv is wide.agent_xyhv and listed.lane_tree is wide.lane_tree
    assert listed.masks is not wide.masks
    # a scene whose sets coincide shares the masks too
    single = straight_road(n_lanes=1)
    assert get_cache(single, "listed").masks is get_cache(single).masks
    # a changed scene rebuilds both
    scene.route_lane_ids = [1]
    assert get_cache(scene, "listed").route_ids == (1,) and get_cache(scene).route_ids == (1, 2, 3)


@pytest.mark.parametrize("bad", ["all", "Listed", None, 1])
def test_bad_values_name_the_parameter(bad):
    scene = three_lanes()
    plans = constant_velocity_plan(10.0)[None]
    calls = [
        lambda: score(scene, plans, route_lanes=bad),
        lambda: score_flat([scene], plans, np.zeros(1, dtype=np.int64), route_lanes=bad),
        lambda: score_human([scene], route_lanes=bad),
        lambda: human_filter_input([scene], route_lanes=bad),
        lambda: score_states([scene], np.zeros((1, 41, 4)), np.zeros(1, dtype=np.int64), route_lanes=bad),
        lambda: Scorer(route_lanes=bad),
        lambda: get_cache(scene, bad),
        lambda: reference_trajectory(scene, route_lanes=bad),
        lambda: on_route_lane_ids(scene, bad),
        lambda: fast_pdm.pdm_closed_reference(scene, None, None, route_lanes=bad),
        lambda: ref.reference_score_batch(scene, plans, route_lanes=bad),
        lambda: SceneMap(scene, bad),
        lambda: ref.on_route_lane_ids(scene, bad),
    ]
    for call in calls:
        with pytest.raises(ValueError, match=r"route_lanes must be one of \['roadblocks', 'listed'\]"):
            call()
    with pytest.raises(ValueError, match="route_lanes"):
        ref.pdm_closed(scene, "pdms", m=SceneMap(scene, "listed"), route_lanes="roadblocks")
