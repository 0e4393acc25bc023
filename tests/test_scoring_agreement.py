"""The fast scorer (``rtw_drive.score``) and the per-plan reference (``rtw_drive.scoring.reference``) agree.

More than 500 (scene, plan) pairs: generated navtest scenes (``rtw_drive.make_scenes``) plus a few
hand-built signalised intersections, each with near-human plans and with plans built deliberately to
collide, leave the road, run a red light, change lanes and brake hard, scored with the defaults (NAVSIM's
quirks reproduced, ``route_lanes="roadblocks"``); about 100 more scored with ``route_lanes="listed"`` (the
on-route lanes of the conformance fixtures), and about 100 more with ``navsim_compat=False`` and an earlier
plan each (EC). Discrete sub-scores must agree exactly, the continuous ones (EP, PDMS, EPDMS, progress,
distances) to 1e-9.
"""

import numpy as np
import pytest
import rtw_drive
from rtw_drive.scoring import score_flat
from rtw_drive.scoring.reference import reference_score_batch
from rtw_drive.testing import (
    add_agent,
    collision_plan,
    constant_velocity_plan,
    hard_brake_plan,
    intersection,
    lane_change_plan,
    off_road_plan,
    red_light_plan,
    route_plan,
)

N_NAVTEST = 30
N_LISTED = 6  #: navtest scenes of the route_lanes="listed" set
N_CORRECTED = 6  #: navtest scenes of the navsim_compat=False set
EXACT = (
    "nc", "nc_epdms", "dac", "ddc", "ddc_v1_1", "tlc", "ttc", "ttc_epdms", "comfort", "comfort_v2", "lk", "hc", "ec",
    "ec_available",
    "collision_1s", "collision_2s", "collision_3s", "collision_1s_stp3", "collision_2s_stp3", "collision_3s_stp3",
    "collision_1s_valid", "collision_2s_valid", "collision_3s_valid",
)  # fmt: skip
CLOSE = (
    "ep", "ep_epdms", "pdms", "epdms", "epdms_unfiltered", "progress", "endpoint_l1",
    "l2_1s", "l2_2s", "l2_3s", "l2_1s_stp3", "l2_2s_stp3", "l2_3s_stp3",
)  # fmt: skip
TOLERANCE = 1e-9


def _plans(scene, rng) -> tuple[list[np.ndarray], list[str]]:
    """Near-human and adversarial plans for one scene, with their category labels."""
    human = scene.human_plan
    v = float(scene.ego.speed)
    plans, labels = [human], ["human"]
    for scale in (0.3, 1.0, 2.0):
        plans.append(human + rng.normal(0.0, scale, (8, 3)) * np.array([1.0, 0.5, 0.05]))
        labels.append("noisy")
    for factor in (0.5, 1.3):
        plans.append(route_plan(scene, v * factor))
        labels.append("route")
    plans.append(constant_velocity_plan(v, rng.uniform(-0.3, 0.3)))
    labels.append("arc")
    for side in (-1.0, 1.0):  # into the lane beside the route (same direction or oncoming, if there is one)
        plans.append(lane_change_plan(max(v, 3.0), side * rng.uniform(3.0, 4.0), duration=rng.uniform(1.5, 3.0)))
        labels.append("lane_change")
    if scene.agents:
        for i in rng.choice(len(scene.agents), size=min(2, len(scene.agents)), replace=False):
            plans.append(collision_plan(scene, int(i), int(rng.integers(8, 36))))
            labels.append("collide")
    for side in (-1.0, 1.0):
        plans.append(off_road_plan(scene, side * rng.uniform(5.0, 14.0)))
        labels.append("off_road")
    red = red_light_plan(scene)
    if red is not None:
        plans.append(red)
        labels.append("red_light")
    plans.append(hard_brake_plan(scene, rng.uniform(6.0, 10.0)))
    labels.append("hard_brake")
    plans.append(np.zeros((8, 3)))
    labels.append("hard_brake")
    return plans, labels


def _intersections(rng) -> list:
    scenes = []
    for command in ("left", "straight", "right", "straight"):
        scene = intersection(command, ["red"] * 41, ego_dist=rng.uniform(4.0, 12.0), ego_speed=rng.uniform(4.0, 9.0),
                             human_accel=-3.0)  # fmt: skip
        add_agent(scene, "vehicle", x=12.0, y=1.75, heading=np.pi, speed=rng.uniform(0.0, 8.0))
        add_agent(scene, "pedestrian", x=-2.0, y=-6.0, heading=np.pi / 2, speed=1.4)
        scenes.append(scene)
    return scenes


def _score_pairs(scenes, rng, navsim_compat: bool = True, with_previous: bool = False, route_lanes: str = "roadblocks"):
    """Both scorers on every plan of every scene: (fast dict of (N,) arrays, reference dicts, plan labels)."""
    all_plans, labels, index = [], [], []
    for s, scene in enumerate(scenes):
        plans, lab = _plans(scene, rng)
        all_plans += plans
        labels += lab
        index += [s] * len(plans)
    plans = np.stack(all_plans)
    index = np.asarray(index)
    # plans made 0.5 s earlier (ego frame then): the same plans, perturbed
    prev = plans + rng.normal(0.0, 0.3, plans.shape) * np.array([1.0, 0.3, 0.02]) if with_previous else None
    fast = score_flat(scenes, plans, index, previous_plans=prev, navsim_compat=navsim_compat, route_lanes=route_lanes)
    slow = [None] * len(plans)
    for s, scene in enumerate(scenes):
        rows = np.flatnonzero(index == s)
        prev_rows = None if prev is None else prev[rows]
        got = reference_score_batch(scene, plans[rows], prev_rows, navsim_compat=navsim_compat, route_lanes=route_lanes)
        for r, m in zip(rows, got, strict=True):
            slow[r] = m
    return fast, slow, labels


@pytest.fixture(scope="module")
def pairs():
    rng = np.random.default_rng(2024)
    scenes = rtw_drive.make_scenes("navtest", rtw_drive.suite_seeds("navtest")[:N_NAVTEST]) + _intersections(rng)
    return _score_pairs(scenes, rng)


@pytest.fixture(scope="module")
def listed_pairs():
    """A smaller set scored with the conformance fixtures' on-route lanes (``route_lanes="listed"``)."""
    rng = np.random.default_rng(11)
    first = N_NAVTEST + N_CORRECTED
    scenes = rtw_drive.make_scenes("navtest", rtw_drive.suite_seeds("navtest")[first : first + N_LISTED])
    return _score_pairs(scenes + _intersections(rng)[:1], rng, route_lanes="listed")


@pytest.fixture(scope="module")
def corrected_pairs():
    """A smaller set scored with NAVSIM's quirks corrected (``navsim_compat=False``) and with earlier plans (EC)."""
    rng = np.random.default_rng(7)
    scenes = rtw_drive.make_scenes("navtest", rtw_drive.suite_seeds("navtest")[N_NAVTEST : N_NAVTEST + N_CORRECTED])
    return _score_pairs(scenes + _intersections(rng)[:2], rng, navsim_compat=False, with_previous=True)


def test_enough_pairs(pairs, listed_pairs, corrected_pairs):
    _, slow, labels = pairs
    assert len(slow) >= 500
    for category in ("collide", "off_road", "red_light", "lane_change", "hard_brake"):
        assert labels.count(category) >= 8, category
    # the two on-route rules differ on lane changes into a same-direction lane: both sets hold such plans
    lane_changes = [m["ddc"] for m, lab in zip(slow, labels, strict=True) if lab == "lane_change"]
    assert 1.0 in lane_changes and min(lane_changes) < 1.0
    _, slow, labels = listed_pairs
    assert len(slow) >= 90
    assert min(m["ddc"] for m, lab in zip(slow, labels, strict=True) if lab == "lane_change") < 1.0
    _, slow, _ = corrected_pairs
    assert len(slow) >= 90
    ec = [m["ec"] for m in slow]
    assert all(m["ec_available"] == 1.0 for m in slow) and 0.0 in ec and 1.0 in ec


def disagreements(fast, slow) -> dict[str, list[int]]:
    """Per key, the pairs where the two scorers differ (exactly for the discrete keys, beyond 1e-9 otherwise)."""
    out = {}
    for key in dict.fromkeys((*rtw_drive.METRIC_KEYS, *EXACT, *CLOSE)):
        ref = np.array([m[key] for m in slow])
        diff = np.abs(np.asarray(fast[key], dtype=np.float64) - ref)
        bad = np.flatnonzero(~(diff <= (0.0 if key in EXACT else TOLERANCE)))
        if len(bad):
            out[key] = bad.tolist()
    return out


@pytest.mark.parametrize("which", ["pairs", "listed_pairs", "corrected_pairs"])
def test_scores_agree(which, request):
    fast, slow, labels = request.getfixturevalue(which)
    bad = disagreements(fast, slow)
    report = {
        key: f"{len(rows)} pairs, e.g. pair {rows[0]} ({labels[rows[0]]}): {fast[key][rows[0]]} vs {slow[rows[0]][key]}"
        for key, rows in bad.items()
    }
    assert not bad, f"{len(slow)} pairs; fast vs reference differ on: {report}"


@pytest.mark.parametrize(
    "category, key, value",
    [("collide", "nc", 0.0), ("off_road", "dac", 0.0), ("red_light", "tlc", 0.0), ("hard_brake", "comfort", 0.0)],
)
def test_adversarial_plans_trigger_their_sub_score(pairs, category, key, value):
    fast, slow, labels = pairs
    rows = [i for i, lab in enumerate(labels) if lab == category]
    hits = [i for i in rows if slow[i][key] == value]
    assert len(hits) >= max(3, len(rows) // 5), f"{category}: {len(hits)} / {len(rows)} plans give {key} = {value}"
    assert all(fast[key][i] == value for i in hits)
