"""The fast scorer (``rtw_drive.score``) and the per-plan reference (``rtw_drive.scoring.reference``) agree.

More than 500 (scene, plan) pairs: generated navtest scenes (``rtw_drive.make_scenes``) plus a few
hand-built signalised intersections, each with near-human plans and with plans built deliberately to
collide, leave the road, run a red light and brake hard. Discrete sub-scores must agree exactly, the
continuous ones (EP, PDMS, EPDMS, progress, distances) to 1e-9.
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
    off_road_plan,
    red_light_plan,
    route_plan,
)

N_NAVTEST = 34
EXACT = (
    "nc", "dac", "ddc", "tlc", "ttc", "ttc_epdms", "comfort", "lk", "hc", "ec", "ec_available",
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


@pytest.fixture(scope="module")
def pairs():
    rng = np.random.default_rng(2024)
    scenes = rtw_drive.make_scenes("navtest", rtw_drive.suite_seeds("navtest")[:N_NAVTEST]) + _intersections(rng)
    all_plans, labels, index = [], [], []
    for s, scene in enumerate(scenes):
        plans, lab = _plans(scene, rng)
        all_plans += plans
        labels += lab
        index += [s] * len(plans)
    plans = np.stack(all_plans)
    index = np.asarray(index)
    fast = score_flat(scenes, plans, index)
    slow = [None] * len(plans)
    for s, scene in enumerate(scenes):
        rows = np.flatnonzero(index == s)
        for r, m in zip(rows, reference_score_batch(scene, plans[rows]), strict=True):
            slow[r] = m
    return fast, slow, labels


def test_enough_pairs(pairs):
    _, slow, labels = pairs
    assert len(slow) >= 500
    for category in ("collide", "off_road", "red_light", "hard_brake"):
        assert labels.count(category) >= 8, category


def test_scores_agree(pairs):
    fast, slow, labels = pairs
    worst = {}
    for key in (*rtw_drive.METRIC_KEYS, *EXACT, *CLOSE):
        ref = np.array([m[key] for m in slow])
        diff = np.abs(fast[key] - ref)
        worst[key] = float(diff.max())
        bad = np.flatnonzero(diff > (0.0 if key in EXACT else TOLERANCE))
        assert not len(bad), (
            f"{key}: {len(bad)} pairs differ, e.g. pair {bad[0]} ({labels[bad[0]]}): {fast[key][bad[0]]} vs {ref[bad[0]]}"
        )
    print(f"\n{len(slow)} pairs; largest |fast - reference| per key: {worst}")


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
