"""Unit tests per sub-score (docs/scoring.md section 3, 5, 6, 7) on hand-built scenes.

Every scene test runs against both scorers: the fast one (``rtw_drive.score``) and the per-plan
reference (``rtw_drive.scoring.reference``).
"""

import numpy as np
import pytest
from rtw_drive import METRIC_KEYS
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_REAR
from rtw_drive.scoring import reference as ref
from rtw_drive.scoring.metrics import comfort as fast_comfort
from rtw_drive.testing import (
    IMPLEMENTATIONS,
    add_agent,
    agent_states,
    constant_accel_plan,
    constant_velocity_plan,
    intersection,
    lane_change_plan,
    score_plan,
    score_plans,
    set_human_from_plan,
    straight_road,
)

STILL = np.zeros((8, 3))


@pytest.fixture(params=IMPLEMENTATIONS)
def impl(request) -> str:
    return request.param


def human_filter_input(scene, implementation):
    """The human trajectory tracked and scored alone (EPDMS rules): the human filter's input."""
    if implementation == "fast":
        from rtw_drive.scoring import get_cache

        return dict(get_cache(scene).variant(True).human)
    return ref.reference_score_human(scene)


# ------------------------------------------------------------------------------------------------ NC
def test_rear_ended_is_not_at_fault(impl):
    # a faster car closes in from behind and touches the ego's rear bumper after about 2 s
    scene = straight_road(ego_speed=5.0, ego_x=50.0)
    add_agent(scene, "vehicle", x=50.0 - EGO_REAR - 2.0 - 2.25, y=0.0, heading=0.0, speed=6.0)
    agent = scene.agents[0]
    assert np.hypot(*(agent.states[-1, :2] - agent.states[0, :2])) > 20.0
    m = score_plan(scene, constant_velocity_plan(5.0), impl)
    assert m["nc"] == 1.0


def test_stopped_ego_hit_is_not_at_fault(impl):
    scene = straight_road(ego_speed=0.0, human_speed=0.0)
    add_agent(scene, "vehicle", x=20.0 + EGO_FRONT + 6.0 + 2.25, y=0.0, heading=np.pi, speed=4.0)  # oncoming, same lane
    m = score_plan(scene, STILL, impl)
    assert m["nc"] == 1.0


def test_hitting_a_stopped_car_is_at_fault(impl):
    scene = straight_road(ego_speed=10.0)
    add_agent(scene, "vehicle", x=45.0, y=0.0, speed=0.0)
    m = score_plan(scene, constant_velocity_plan(10.0), impl)
    assert m["nc"] == 0.0
    assert m["ep"] == 0.0 and m["pdms"] == 0.0  # a zero multiplier zeroes EP and PDMS


def test_hitting_a_cone_gives_half(impl):
    scene = straight_road(ego_speed=10.0)
    add_agent(scene, "static", x=45.0, y=0.0, subtype="cone")
    m = score_plan(scene, constant_velocity_plan(10.0), impl)
    assert m["nc"] == 0.5
    assert m["pdms"] == pytest.approx(0.5 * (5 * m["ep"] + 5 * m["ttc"] + 2 * m["comfort"]) / 12)


def test_agent_in_contact_at_start(impl):
    # a stopped car already overlapping the ego at t = 0: NAVSIM v1.1 (PDMS) keeps it, so driving on is an
    # at-fault collision; v2 (EPDMS) removes such agents from every step before scoring
    scene = straight_road(ego_speed=10.0)
    add_agent(scene, "vehicle", x=20.0 + EGO_FRONT + 1.0, y=0.0, speed=0.0)
    m = score_plan(scene, constant_velocity_plan(10.0), impl)
    assert m["nc"] == 0.0 and m["ttc"] == 0.0 and m["pdms"] == 0.0
    assert m["nc_epdms"] == 1.0 and m["ttc_epdms"] == 1.0 and m["epdms"] > 0.0


def test_stopped_agent_is_judged_at_its_first_step(impl):
    # a car that stands still when it first appears and then pulls out into the ego's side: NAVSIM takes it as
    # a stopped track (at fault for the ego), although it moves at the contact
    scene = straight_road(n_lanes=2, ego_speed=8.0)
    x0 = 20.0 + 8.0 * 2.0  # where the ego's rear axle is at t = 2 s
    states = agent_states(x0 + 1.461, 3.5, 0.0, 0.0)
    t = np.arange(41) * 0.1
    states[:, 1] = np.where(t < 1.5, 3.5, 3.5 - 2.2 * (t - 1.5))  # from 1.5 s it moves sideways at 2.2 m/s ...
    states[:, 3] = np.where(t < 1.5, 0.0, 2.2)  # ... the speed the stopped test would see at the contact
    states[:, 0] = x0 + 1.461 + 8.0 * np.maximum(t - 2.0, 0.0)  # and keeps pace with the ego after 2 s
    add_agent(scene, "vehicle", 0.0, 0.0, states=states)
    m = score_plan(scene, constant_velocity_plan(8.0), impl)
    assert m["nc"] == 0.0 and m["nc_epdms"] == 0.0


# ------------------------------------------------------------------------------------------------ DAC
@pytest.mark.parametrize("lateral, dac", [(-0.55, 0.0), (-0.45, 1.0)])
def test_one_corner_off_road(impl, lateral, dac):
    # one-lane road y in [-1.75, 1.75]; the ego yawed right by 0.02 rad: only the front-right corner
    # (y = lateral - 0.081 - 1.148) can leave the road
    scene = straight_road(n_lanes=1, ego_speed=0.0, ego_lateral=lateral, ego_heading=-0.02, human_speed=0.0)
    corners = ref.ego_corners(*scene.ego.pose)
    outside = [y < -1.75 for _, y in corners]
    assert sum(outside) == (1 if dac == 0.0 else 0)
    m = score_plan(scene, STILL, impl)
    assert m["dac"] == dac


def test_leaving_the_road_sideways(impl):
    scene = straight_road(n_lanes=2, ego_speed=10.0)
    m = score_plan(scene, lane_change_plan(10.0, -6.0, 2.0), impl)
    assert m["dac"] == 0.0 and m["pdms"] == 0.0 and m["epdms"] == 0.0


# ------------------------------------------------------------------------------------------------ TLC
@pytest.mark.parametrize("light, tlc", [("red", 0.0), ("green", 1.0), ("yellow", 1.0)])
def test_crossing_the_stop_line(impl, light, tlc):
    # the human stops before the line; the plan drives on into the intersection
    scene = intersection("straight", light, ego_dist=20.0, ego_speed=8.0, human_accel=-3.0)
    m = score_plan(scene, constant_velocity_plan(8.0), impl)
    assert m["tlc"] == tlc
    if tlc == 0.0:
        assert m["epdms"] == 0.0
        assert m["pdms"] > 0.5  # TLC is not part of PDMS


def test_stopping_at_red_keeps_tlc(impl):
    scene = intersection("straight", "red", ego_dist=20.0, ego_speed=8.0, human_accel=-3.0)
    m = score_plan(scene, constant_accel_plan(8.0, -3.0), impl)
    assert m["tlc"] == 1.0


# ------------------------------------------------------------------------------------------------ EP
def test_standing_still_on_a_free_road_gets_no_progress(impl):
    scene = straight_road(ego_speed=0.0, human_speed=0.0)
    m = score_plan(scene, STILL, impl)
    assert m["progress"] == pytest.approx(0.0, abs=1e-9)
    assert m["ep"] == 0.0


def test_faster_than_every_proposal_gets_full_progress(impl):
    scene = straight_road(ego_speed=15.0, speed_limit=15.0)
    m = score_plan(scene, constant_velocity_plan(20.0), impl)
    assert m["progress"] > 70.0
    assert m["ep"] == 1.0  # its own progress is the denominator


def test_progress_below_threshold_gives_full_ep(impl):
    # a stopped car 1 m ahead: no proposal can make 5 m of progress, so EP = 1 for a safe plan
    scene = straight_road(ego_speed=0.0, human_speed=0.0)
    add_agent(scene, "vehicle", x=20.0 + EGO_FRONT + 1.0 + 2.25, y=0.0, speed=0.0)
    m = score_plan(scene, STILL, impl)
    assert m["nc"] == 1.0 and m["ep"] == 1.0


def test_progress_is_a_fraction_of_the_best_proposal(impl):
    scene = straight_road(ego_speed=10.0, speed_limit=15.0)
    slow, fast = score_plans(scene, np.stack([constant_velocity_plan(5.0), constant_velocity_plan(10.0)]), impl)
    assert 0.0 < slow["ep"] < fast["ep"] < 1.0
    # same denominator: the ratio of EPs is the ratio of progresses
    assert slow["ep"] / fast["ep"] == pytest.approx(slow["progress"] / fast["progress"], rel=1e-9)


# ------------------------------------------------------------------------------------------------ DDC, LK, TTC
@pytest.mark.parametrize("speed, ddc", [(1.5, 1.0), (3.0, 0.5), (8.0, 0.0)])
def test_driving_in_the_oncoming_lane(impl, speed, ddc):
    # the ego sits in the oncoming lane (its centre outside every same-direction lane) for the whole 4 s:
    # the largest 1 s sum of displacements is about `speed` metres
    scene = straight_road(n_lanes=1, n_oncoming=1, ego_speed=speed, ego_lateral=3.5)
    m = score_plan(scene, constant_velocity_plan(speed), impl)
    assert m["ddc"] == ddc
    assert m["pdms"] > 0.5  # DDC has weight 0 in PDMS


def test_ddc_in_own_lane(impl):
    scene = straight_road(n_lanes=1, n_oncoming=1, ego_speed=10.0)
    assert score_plan(scene, constant_velocity_plan(10.0), impl)["ddc"] == 1.0


@pytest.mark.parametrize("offset, lk", [(0.3, 1.0), (1.0, 0.0)])
def test_lane_keeping(impl, offset, lk):
    scene = straight_road(ego_speed=10.0, ego_lateral=offset)
    plan = constant_velocity_plan(10.0)
    m = score_plan(scene, plan, impl)
    assert m["lk"] == lk


def test_ttc_for_an_obstacle_the_plan_steers_around(impl):
    # a cone 10 m ahead of the front bumper: the ego's straight projection hits it, the lane change avoids it
    scene = straight_road(n_lanes=3, ego_speed=10.0)
    add_agent(scene, "static", x=20.0 + EGO_FRONT + 10.0, y=-0.5, subtype="cone")
    m = score_plan(scene, lane_change_plan(10.0, 3.5, 2.0), impl)
    assert m["nc"] == 1.0 and m["dac"] == 1.0
    assert m["ttc"] == 0.0 and m["ttc_epdms"] == 0.0
    free = straight_road(n_lanes=3, ego_speed=10.0)
    assert score_plan(free, lane_change_plan(10.0, 3.5, 2.0), impl)["ttc"] == 1.0


def _score_states(scene, states, implementation):
    """Closed-loop scores of given (41, 4) states (not tracked), from either implementation."""
    if implementation == "fast":
        from rtw_drive.scoring import score_states

        return {k: float(v[0]) for k, v in score_states([scene], states[None], np.zeros(1, dtype=np.int64)).items()}
    return ref.reference_score_states(scene, states)


def test_ttc_horizons(impl):
    # given states: the ego stands at its start, reporting 1 m/s up to 3.1 s and 10 m/s after; a car present only
    # at t = 4 s stands 5 m ahead of its front bumper. Only the 0.6 s projection from t = 3.4 s (6 m) reaches it:
    # a TTC hit for PDMS (NAVSIM v1.1 tests 0 ... 4 s), none for EPDMS (v2 tests 0 ... 3.1 s), and no collision
    scene = straight_road(ego_speed=1.0)
    states = np.zeros((41, 4))
    states[:, :3] = scene.ego.pose
    states[:, 3] = np.where(np.arange(41) <= 31, 1.0, 10.0)
    agent = add_agent(scene, "vehicle", x=scene.ego.pose[0] + EGO_FRONT + 5.0 + 2.25, y=0.0, speed=0.0)
    agent.valid = np.arange(41) == 40
    m = _score_states(scene, states, impl)
    assert m["nc"] == m["nc_epdms"] == 1.0
    assert m["ttc"] == 0.0 and m["ttc_epdms"] == 1.0


def test_ttc_projects_a_reversing_ego_forward(impl):
    # reversing at 2 m/s towards nothing, a parked car 0.3 m ahead of the front bumper: NAVSIM moves the
    # footprint along the heading by |speed| dt, so the 0.3 s projection meets the car ahead
    scene = straight_road(ego_speed=-2.0, human_speed=0.0)
    add_agent(scene, "vehicle", x=20.0 + EGO_FRONT + 0.3 + 2.25, y=0.0, speed=0.0)
    plan = np.column_stack([-2.0 * 0.5 * np.arange(1, 9), np.zeros(8), np.zeros(8)])
    m = score_plan(scene, plan, impl)
    assert m["nc"] == 1.0 and m["ttc"] == 0.0


# ------------------------------------------------------------------------------------------------ comfort
def _signals(impl_name, lon, lat, heading):
    if impl_name == "fast":
        sig = fast_comfort.comfort_signals(np.asarray(lon)[None], np.asarray(lat)[None], np.asarray(heading)[None])
        return bool(fast_comfort.is_comfortable(sig)[0])
    return ref.is_comfortable(ref.comfort_signals(np.asarray(lon), np.asarray(lat), np.asarray(heading)))


def _ramp_lon_jerk_gain() -> float:
    """Peak filtered longitudinal jerk of a unit ramp of 15 states (the even window 8 of the acceleration
    smoothing shifts the interior by half a step, so the filtered jerk of a ramp is not its slope)."""
    from scipy.signal import savgol_filter

    t = np.arange(15) * 0.1
    return float(np.max(np.abs(savgol_filter(savgol_filter(t, 8, 2), 15, 2, deriv=1, delta=0.1))))


def _case(name, value):
    """Synthetic (lon accel, lat accel, heading) signals whose filtered ``name`` signal equals ``value``."""
    t41, t15, t6, t10 = (np.arange(n) * 0.1 for n in (41, 15, 6, 10))
    if name == "lon_accel":
        return np.full(41, value), np.zeros(41), np.zeros(41)
    if name == "lat_accel":
        return np.zeros(41), np.full(41, value), np.zeros(41)
    if name == "lon_jerk":  # ramp from -3.9 m/s^2 over 1.4 s whose filtered jerk peaks at `value`
        return -3.9 + value / _ramp_lon_jerk_gain() * t15, np.zeros(15), np.zeros(15)
    if name == "jerk":  # lateral ramp 0.1 -> < 4.3 m/s^2 over 0.5 s (no longitudinal part)
        return np.zeros(6), 0.1 + value * t6, np.zeros(6)
    if name == "yaw_rate":
        return np.zeros(41), np.zeros(41), value * t41
    if name == "yaw_accel":  # yaw rate -0.9 -> < 0.85 rad/s over 0.9 s
        return np.zeros(10), np.zeros(10), -0.9 * t10 + 0.5 * value * t10**2
    raise KeyError(name)


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS)
@pytest.mark.parametrize(
    "name, inside, outside",
    [
        ("lon_accel", 2.39, 2.41),
        ("lon_accel", -4.04, -4.06),
        ("lat_accel", 4.88, 4.90),
        ("lat_accel", -4.88, -4.90),
        ("jerk", 8.36, 8.38),
        ("lon_jerk", 4.12, 4.14),
        ("yaw_rate", 0.94, 0.96),
        ("yaw_rate", -0.94, -0.96),
        ("yaw_accel", 1.92, 1.94),
    ],
)
def test_comfort_bounds(implementation, name, inside, outside):
    assert _signals(implementation, *_case(name, inside))
    assert not _signals(implementation, *_case(name, outside))


def test_comfort_signals_are_exact_on_polynomials():
    for name, value in (("lon_jerk", 4.12), ("jerk", 8.36), ("yaw_accel", 1.92), ("yaw_rate", 0.94)):
        lon, lat, heading = _case(name, value)
        fast = fast_comfort.comfort_signals(lon[None], lat[None], heading[None])
        slow = ref.comfort_signals(lon, lat, heading)
        if name == "lon_jerk":
            assert np.max(np.abs(slow[name])) == pytest.approx(value, abs=1e-7)
        else:
            np.testing.assert_allclose(slow[name], value, atol=1e-7)
        for key in slow:
            np.testing.assert_allclose(fast[key][0], slow[key], atol=1e-9)


def test_hard_braking_is_uncomfortable(impl):
    scene = straight_road(ego_speed=12.0)
    smooth, hard = score_plans(scene, np.stack([constant_velocity_plan(12.0), constant_accel_plan(12.0, -8.0)]), impl)
    assert smooth["comfort"] == 1.0 and hard["comfort"] == 0.0


def test_history_comfort_sees_the_past(impl):
    # a past that decelerated at 6 m/s^2 is uncomfortable whatever the plan; a steady past is not
    scene = straight_road(ego_speed=10.0)
    assert score_plan(scene, constant_velocity_plan(10.0), impl)["hc"] == 1.0
    scene = straight_road(ego_speed=10.0)  # a fresh scene: the fast scorer caches per scene object
    t = np.arange(16)[::-1] * 0.1  # seconds before t = 0
    back = 10.0 * t + 0.5 * 6.0 * t**2  # it was faster before, braking at 6 m/s^2
    scene.ego.past_poses[:, 0] = scene.ego.pose[0] - back
    scene.ego.acceleration = -6.0
    assert score_plan(scene, constant_velocity_plan(10.0), impl)["hc"] == 0.0


def test_extended_comfort_without_history(impl):
    m = score_plan(straight_road(), constant_velocity_plan(10.0), impl)
    assert m["ec"] == 1.0 and m["ec_available"] == 0.0


def test_extended_comfort_compares_with_the_previous_plan():
    from rtw_drive.scoring import score

    scene = straight_road(ego_speed=10.0)
    plan = constant_velocity_plan(10.0)
    same = plan.copy()  # the plan made 0.5 s earlier: the same constant speed
    brake = constant_accel_plan(10.0, -3.0)
    for prev, ec in ((same, 1.0), (brake, 0.0)):
        fast = score([scene], plan[None, None], previous_plans=prev[None, None])
        slow = ref.reference_score(scene, plan, previous_plan=prev)
        assert fast["ec"][0, 0] == slow["ec"] == ec
        assert fast["ec_available"][0, 0] == slow["ec_available"] == 1.0


# ------------------------------------------------------------------------------------------------ aggregates
def _aggregate_scenes():
    a = straight_road(ego_speed=10.0)
    add_agent(a, "vehicle", x=70.0, y=0.0, speed=4.0)
    b = intersection("left", "green", ego_speed=8.0)
    c = straight_road(n_lanes=1, n_oncoming=1, ego_speed=4.0, ego_lateral=3.5)
    plans = np.stack([constant_velocity_plan(10.0), constant_accel_plan(9.0, -2.0), lane_change_plan(8.0, 3.5, 2.5)])
    return [(a, plans), (b, plans), (c, plans)]


def _epdms(sub: dict, ec_available: bool) -> float:
    mult = sub["nc"] * sub["dac"] * sub["ddc"] * sub["tlc"]
    weighted = 5 * sub["ep"] + 5 * sub["ttc"] + 2 * sub["lk"] + 2 * sub["hc"]
    return mult * ((weighted + 2 * sub["ec"]) / 16 if ec_available else weighted / 14)


def test_pdms_and_epdms_formulas(impl):
    for scene, plans in _aggregate_scenes():
        human = human_filter_input(scene, impl)
        assert human["ep"] == human["hc"] == 1.0  # scored alone, without history
        for m in score_plans(scene, plans, impl):
            assert set(METRIC_KEYS) <= set(m)
            pdms = m["nc"] * m["dac"] * (5 * m["ep"] + 5 * m["ttc"] + 2 * m["comfort"]) / 12
            assert m["pdms"] == pytest.approx(pdms, abs=1e-12)
            sub = {k: m[k] for k in ("dac", "ddc", "tlc", "lk", "hc", "ec")}
            sub["nc"], sub["ep"], sub["ttc"] = m["nc_epdms"], m["ep_epdms"], m["ttc_epdms"]
            assert m["ec_available"] == 0.0  # a single query: EC's weight is 0
            assert m["epdms_unfiltered"] == pytest.approx(_epdms(sub, False), abs=1e-12)
            f = {k: 1.0 if k != "ec" and human[k] == 0.0 else v for k, v in sub.items()}
            assert m["epdms"] == pytest.approx(_epdms(f, False), abs=1e-12)


def test_epdms_weighs_ec_when_available():
    from rtw_drive.scoring import score

    scene = straight_road(ego_speed=10.0)
    plan = constant_velocity_plan(10.0)
    m = {k: v[0] for k, v in score(scene, plan[None], previous_plans=plan[None]).items()}
    sub = {k: m[k] for k in ("dac", "ddc", "tlc", "lk", "hc", "ec")}
    sub["nc"], sub["ep"], sub["ttc"] = m["nc_epdms"], m["ep_epdms"], m["ttc_epdms"]
    assert m["ec_available"] == 1.0
    assert m["epdms_unfiltered"] == pytest.approx(_epdms(sub, True), abs=1e-12)


def test_human_filter(impl):
    # the plan runs the red light; a human who also runs it gets TLC 0, so the plan's TLC counts as 1
    runner = intersection("straight", "red", ego_dist=20.0, ego_speed=8.0)
    stopper = intersection("straight", "red", ego_dist=20.0, ego_speed=8.0, human_accel=-3.0)
    plan = constant_velocity_plan(8.0)
    assert human_filter_input(runner, impl)["tlc"] == 0.0 and human_filter_input(stopper, impl)["tlc"] == 1.0
    m_run, m_stop = score_plan(runner, plan, impl), score_plan(stopper, plan, impl)
    assert m_run["tlc"] == m_stop["tlc"] == 0.0
    assert m_stop["epdms"] == 0.0 and m_stop["epdms_unfiltered"] == 0.0
    assert m_run["epdms_unfiltered"] == 0.0 and m_run["epdms"] > 0.5
    assert m_run["pdms"] == pytest.approx(m_stop["pdms"], abs=1e-12)  # PDMS has no filter


def test_human_scores_well_on_hand_built_scenes(impl):
    road = straight_road(ego_speed=10.0)
    h = score_plan(road, road.human_plan, impl)
    assert h["nc"] == h["dac"] == h["ddc"] == h["tlc"] == 1.0 and h["pdms"] > 0.8
    # the tracked right turn puts the box centre 0.1 m over the centre line, outside the on-route exit lane,
    # for 0.4 s (2.4 m of counted displacement): DDC 0.5, as NAVSIM counts it
    turn = intersection("right", "green", ego_speed=6.0)
    h = score_plan(turn, turn.human_plan, impl)
    assert h["nc"] == h["dac"] == h["tlc"] == 1.0 and h["ddc"] == h["ddc_v1_1"] == 0.5 and h["pdms"] > 0.8


# ------------------------------------------------------------------------------------------------ open loop
def test_l2_conventions(impl):
    scene = straight_road(ego_speed=10.0)
    human = scene.human_plan
    err = 0.5 * np.arange(1, 9)  # 0.5 m more error per waypoint, sideways
    plan = human + np.column_stack([np.zeros(8), err, np.zeros(8)])
    m = score_plan(scene, plan, impl)
    for sec in (1, 2, 3):
        k = 2 * sec
        assert m[f"l2_{sec}s"] == pytest.approx(err[k - 1]) == pytest.approx(m[f"l2_{sec}s_uniad"])
        assert m[f"l2_{sec}s_stp3"] == pytest.approx(err[:k].mean())


def test_open_loop_collision_conventions(impl):
    # the plan holds the left lane; an agent appears only at t = 2 s, exactly where the plan is then
    scene = straight_road(ego_speed=10.0)
    plan = constant_velocity_plan(10.0) + np.array([0.0, 3.5, 0.0])
    world = scene.plan_to_world(plan)
    states = np.zeros((41, 4))
    states[:, :3] = [world[3, 0] + 1.461, world[3, 1], 0.0]
    agent = add_agent(scene, "vehicle", 0.0, 0.0, states=states)
    agent.valid = np.zeros(41, dtype=bool)
    agent.valid[20] = True
    m = score_plan(scene, plan, impl)
    assert (m["collision_1s"], m["collision_2s"], m["collision_3s"]) == (0.0, 1.0, 0.0)
    assert m["collision_1s_stp3"] == 0.0
    assert m["collision_2s_stp3"] == pytest.approx(1 / 4)
    assert m["collision_3s_stp3"] == pytest.approx(1 / 6)


def test_open_loop_collision_leaves_out_human_collisions(impl):
    # the agent is where the human is at t = 2 s: that step is left out for the plan too
    scene = straight_road(ego_speed=10.0)
    hx, hy, hh, _ = scene.human_states[20]
    states = np.zeros((41, 4))
    states[:, :3] = [hx + 1.461, hy, hh]
    agent = add_agent(scene, "vehicle", 0.0, 0.0, states=states)
    agent.valid = np.zeros(41, dtype=bool)
    agent.valid[20] = True
    m = score_plan(scene, scene.human_plan, impl)
    assert m["collision_2s"] == 0.0 and m["collision_2s_valid"] == 0.0
    assert m["collision_1s_valid"] == 1.0 and m["collision_2s_stp3"] == 0.0


def test_endpoint_distance(impl):
    scene = straight_road(ego_speed=10.0)
    plan = scene.human_plan.copy()
    plan[-1, :2] += [3.0, -4.0]
    plan[:-1, :2] += 100.0  # only the last waypoint counts
    assert score_plan(scene, plan, impl)["endpoint_l1"] == pytest.approx(7.0)
    assert score_plan(scene, scene.human_plan, impl)["endpoint_l1"] == pytest.approx(0.0, abs=1e-9)


def test_human_plan_scores_like_the_human(impl):
    scene = straight_road(ego_speed=10.0)
    set_human_from_plan(scene, constant_velocity_plan(10.0))
    m = score_plan(scene, scene.human_plan, impl)
    assert m["l2_3s"] == pytest.approx(0.0, abs=1e-9)
    assert m["nc"] == m["dac"] == 1.0
