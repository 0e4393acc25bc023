"""Property tests (hypothesis) of both scorers: ranges, invariance to moving and rotating the whole scene,
plans cut short, determinism. Examples are derandomised so that every run checks the same cases."""

import numpy as np
import pytest
import rtw_drive
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from rtw_drive import METRIC_KEYS, Scene
from rtw_drive.testing import (
    add_agent,
    agent_states,
    intersection,
    lane_change_plan,
    score_plans,
    straight_road,
    transform_scene,
)

DISCRETE = {
    "nc": {0.0, 0.5, 1.0},
    "nc_epdms": {0.0, 0.5, 1.0},
    "ddc_v1_1": {0.0, 0.5, 1.0},
    "comfort_v2": {0.0, 1.0},
    "dac": {0.0, 1.0},
    "ddc": {0.0, 0.5, 1.0},
    "tlc": {0.0, 1.0},
    "ttc": {0.0, 1.0},
    "ttc_epdms": {0.0, 1.0},
    "comfort": {0.0, 1.0},
    "lk": {0.0, 1.0},
    "hc": {0.0, 1.0},
    "ec": {0.0, 1.0},
}
UNIT = ("ep", "ep_epdms", "pdms", "epdms", "epdms_unfiltered", "collision_1s", "collision_2s", "collision_3s")
NONNEG = ("endpoint_l1", "l2_1s", "l2_2s", "l2_3s", "progress")


def _settings(n: int):
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# Values are offset by odd amounts so that shrinking does not land exactly on a threshold (2 m, 5 m, ...),
# where the last bit of a rotated coordinate could decide.
speeds = st.floats(0.0, 15.0).map(lambda v: round(v, 2) + 0.013)
agents = st.lists(
    st.tuples(
        st.sampled_from(["vehicle", "vehicle", "pedestrian", "static"]),
        st.floats(4.0, 60.0),  # metres ahead of the ego rear axle
        st.sampled_from([-3.5, 0.0, 3.5]),
        st.floats(0.0, 12.0),
        st.floats(-3.0, 1.0),
        st.booleans(),  # oncoming
    ),
    max_size=3,
)


NAVTEST_SEEDS = [int(v) for v in rtw_drive.suite_seeds("navtest")[:64]]


@st.composite
def scenes(draw) -> Scene:
    branch = draw(st.integers(0, 4))
    if branch == 4:  # a generated navtest scene, as it comes
        return rtw_drive.make_scenes("navtest", [draw(st.sampled_from(NAVTEST_SEEDS))])[0]
    if branch == 0:
        scene = intersection(
            draw(st.sampled_from(["left", "straight", "right"])),
            draw(st.sampled_from(["green", "red", ["green"] * 15 + ["red"] * 26])),
            ego_dist=draw(st.floats(3.0, 25.0)),
            ego_speed=draw(speeds),
        )
        x0, y0 = scene.ego.pose[:2]
    else:
        n_lanes = draw(st.integers(1, 3))
        scene = straight_road(
            n_lanes=n_lanes,
            ego_lane=draw(st.integers(0, n_lanes - 1)),
            n_oncoming=draw(st.integers(0, 1)),
            ego_speed=draw(speeds),
            ego_lateral=draw(st.floats(-0.6, 0.6)),
        )
        x0, y0 = scene.ego.pose[:2]
    for kind, dx, dy, v, a, oncoming in draw(agents):
        heading = np.pi if oncoming else 0.0
        add_agent(scene, kind, x=x0 + dx + 0.031, y=y0 + dy, heading=heading, speed=v, accel=a)
    return scene


@st.composite
def plans(draw, speed: float | None = None) -> np.ndarray:
    """An arc, lane change or constant-acceleration plan, at a drawn start speed or at ``speed``."""
    kind = draw(st.sampled_from(["arc", "lane_change", "accel"]))
    speed = draw(speeds) if speed is None else speed
    if kind == "lane_change":
        return lane_change_plan(speed, draw(st.floats(-7.0, 7.0)), draw(st.floats(1.0, 3.5)))
    accel = draw(st.floats(-6.0, 2.0)) if kind == "accel" else 0.0
    yaw_rate = draw(st.floats(-0.4, 0.4)) if kind == "arc" else 0.0
    return agent_states(0.0, 0.0, 0.0, speed, accel, yaw_rate)[5::5, :3].copy()


def _check_ranges(m: dict[str, float], navsim_compat: bool = True) -> None:
    assert set(METRIC_KEYS) <= set(m)
    for key in METRIC_KEYS:
        assert np.isfinite(m[key]), key
    for key, allowed in DISCRETE.items():
        assert m[key] in allowed, (key, m[key])
    for key in UNIT:
        assert -1e-12 <= m[key] <= 1.0 + 1e-12, (key, m[key])
    for key in NONNEG:
        assert m[key] >= 0.0, (key, m[key])
    if navsim_compat:  # NAVSIM v1.1's EP of PDMS is 0 where NC * DAC is (quirk 2)
        assert m["ep"] == 0.0 or m["nc"] * m["dac"] > 0


@pytest.mark.parametrize("impl, n", [("fast", 50), ("reference", 8)])
def test_every_score_in_range(impl, n):
    @_settings(n)
    @given(scene=scenes(), plan_list=st.lists(plans(), min_size=1, max_size=3))
    def check(scene, plan_list):
        for m in score_plans(scene, np.stack(plan_list), impl):
            _check_ranges(m)

    check()


def test_every_corrected_score_in_range():
    """The same ranges with ``navsim_compat=False`` (the corrected rules of docs/scoring.md section 5.1)."""

    @_settings(25)
    @given(scene=scenes(), plan_list=st.lists(plans(), min_size=1, max_size=3))
    def check(scene, plan_list):
        out = rtw_drive.score(scene, np.stack(plan_list), navsim_compat=False)
        for g in range(len(plan_list)):
            _check_ranges({k: float(v[g]) for k, v in out.items()}, navsim_compat=False)

    check()


@pytest.mark.parametrize("impl, n", [("fast", 40), ("reference", 5)])
def test_moving_and_rotating_the_scene_changes_no_score(impl, n):
    @_settings(n)
    @given(
        scene=scenes(),
        plan_list=st.lists(plans(), min_size=1, max_size=3),
        dx=st.floats(-500.0, 500.0),
        dy=st.floats(-500.0, 500.0),
        dtheta=st.floats(-np.pi, np.pi),
    )
    def check(scene, plan_list, dx, dy, dtheta):
        p = np.stack(plan_list)
        moved = transform_scene(scene, dx, dy, dtheta)
        for a, b in zip(score_plans(scene, p, impl), score_plans(moved, p, impl), strict=True):
            for key in a:
                if key in DISCRETE or key.startswith("collision") or key == "invalid":
                    assert a[key] == b[key], key
                else:
                    assert a[key] == pytest.approx(b[key], rel=1e-6, abs=1e-6), key

    check()


def _cut_short(plan: np.ndarray, fraction: float) -> np.ndarray:
    """The same path, stopping after ``fraction`` of its length (poses past that point sit at it)."""
    pts = np.vstack([[0.0, 0.0, 0.0], plan])
    seg = np.hypot(*np.diff(pts[:, :2], axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s_cut = np.minimum(s[1:], fraction * s[-1])
    x, y = np.interp(s_cut, s, pts[:, 0]), np.interp(s_cut, s, pts[:, 1])
    idx = np.clip(np.searchsorted(s, s_cut, side="left"), 1, len(pts) - 1)
    return np.column_stack([x, y, pts[idx, 2]])


#: metres. The tracker's velocity reference is nuPlan's regularised least-squares fit of the poses
#: (docs/scoring.md section 2), which undershoots below 0 after an abrupt stop (-0.015 m/s for a 0.26 m creep), so a
#: plan that stops a little further can brake a little harder when both are far beyond what the ego can follow
#: (ego at 9.7 m/s): seen up to 2.7e-4 m. Tracked progress is monotone in the plan only up to this.
PROGRESS_TOL = 1e-3


def _check_cut_short(scene: Scene, plan: np.ndarray, fraction: float, impl: str) -> bool:
    """Check the plan cut short against the full plan; False (nothing checked) when the full plan is unsafe."""
    full, cut = score_plans(scene, np.stack([plan, _cut_short(plan, fraction)]), impl)
    # a plan that collides or leaves the road has EP 0 whatever its length: compare safe plans only
    if full["nc"] * full["dac"] == 0:
        return False
    assert cut["progress"] <= full["progress"] + PROGRESS_TOL
    # EP = progress / D with D > 5 m (EP = 1 for both plans otherwise): the same tolerance in EP units
    assert cut["ep"] <= full["ep"] + PROGRESS_TOL / 5.0
    return True


@pytest.mark.parametrize("impl, n", [("fast", 40), ("reference", 5)])
def test_a_plan_cut_short_never_gains_progress(impl, n):
    # Plans start at the ego's speed: for a plan the ego cannot follow at all (a 0.01 m/s sideways creep
    # while it drives at 7 m/s) the tracked path is the controller's, and its progress says nothing of the plan's.
    @_settings(n)
    @given(data=st.data(), fraction=st.floats(0.0, 0.95))
    def check(data, fraction):
        scene = data.draw(scenes(), label="scene")
        plan = data.draw(plans(speed=float(scene.ego.speed)), label="plan")
        assume(_check_cut_short(scene, plan, fraction, impl))

    check()


@pytest.mark.parametrize("impl", ["fast", "reference"])
@pytest.mark.parametrize(("speed", "accel"), [(0.013, -1.0), (1.013, -2.0)])
def test_a_plan_cut_short_to_standstill_at_speed(impl, speed, accel):
    """Cases hypothesis found: at 9.7 m/s, plans that creep 8.45e-5 m / 0.2565 m and stop, against staying put,
    are tracked to progresses 8.8e-8 m / 2.7e-4 m apart with the standstill one ahead (see PROGRESS_TOL)."""
    scene = rtw_drive.make_scenes("navtest", [10000])[0]
    plan = agent_states(0.0, 0.0, 0.0, speed, accel, 0.0)[5::5, :3].copy()
    assert _check_cut_short(scene, plan, 0.0, impl)


@pytest.mark.parametrize("impl, n", [("fast", 10), ("reference", 2)])
def test_scoring_is_deterministic(impl, n):
    @_settings(n)
    @given(scene=scenes(), plan_list=st.lists(plans(), min_size=1, max_size=3))
    def check(scene, plan_list):
        p = np.stack(plan_list)
        first = score_plans(scene, p, impl)
        again = score_plans(scene, p, impl)  # same scene object (the fast scorer's cache is warm)
        rebuilt = score_plans(Scene.from_json(scene.to_json()), p, impl)  # an identical fresh scene
        assert first == again == rebuilt

    check()
