"""The batched scorer against NAVSIM's and nuPlan's released code, plan by plan (docs/scoring.md section 9).

The fixtures in ``tests/data/conformance`` (see its README) hold 64 scenes and 769 plans with the values
NAVSIM v1.1 (PDMS) and NAVSIM v2 (EPDMS) compute for them, and nuPlan's tracker's final poses. Discrete
sub-scores must be equal, EP and the aggregates within 1e-6, poses within 1 cm, each on at least 99.5 % of the
plans (every disagreeing plan is named in the message, with the agreement in percent). Today all agree.

EP, PDMS and EPDMS depend on the reference trajectory of PDM-Closed (:mod:`rtw_drive.scoring.pdm_closed`,
docs/scoring.md section 4); the sub-scores do not.

The fixtures were made by handing NAVSIM exactly ``scene.route_lane_ids`` as its on-route lanes, so the
comparisons score with ``route_lanes="listed"``. The default, ``"roadblocks"`` (NAVSIM's own rule on its maps:
the lanes beside the route running the same way count too), is checked for what it may change: only DDC and the
EPDMS built on it, and DDC only upwards.
"""

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
import rtw_drive
from rtw_drive.scoring import ROUTE_LANES, get_cache, score_flat, track_plans
from rtw_drive.scoring.cache import initial_state
from rtw_drive.scoring.metrics import comfort
from rtw_drive.scoring.tracking import ACCEL, HEADING, SPEED, YAW_ACCEL, YAW_RATE, track

DATA = Path(__file__).parent / "data" / "conformance"
MIN_AGREEMENT = 0.995
POSE_TOLERANCE = 0.01  # m
VALUE_TOLERANCE = 1e-6
#: The fixtures' on-route lanes: NAVSIM was handed exactly scene.route_lane_ids (tests/data/conformance/README.md).
FIXTURE_ROUTE_LANES = "listed"


def _load(name: str) -> dict:
    with gzip.open(DATA / name, "rt") as f:
        return json.load(f)


@pytest.fixture(scope="module")
def fixture():
    v1, v2 = _load("navsim_v1_1.json.gz"), _load("navsim_v2.json.gz")
    scenes, plans, index, names, e1, e2, navsim_states = [], [], [], [], [], [], []
    for s, (r1, r2) in enumerate(zip(v1["scenes"], v2["scenes"], strict=True)):
        scene = rtw_drive.Scene.from_dict(r1["scene"])
        assert r2["scene"]["scene_id"] == scene.scene_id
        scenes.append(scene)
        for p1, p2 in zip(r1["plans"], r2["plans"], strict=True):
            assert p1["name"] == p2["name"] and p1["poses"] == p2["poses"]
            plans.append(p1["poses"])
            index.append(s)
            names.append(f"{scene.scene_id}:{p1['name']}")
            e1.append(p1["expected"])
            e2.append(p2["expected"])
            navsim_states.append(p1["navsim_states"])
    plans, index = np.asarray(plans, dtype=np.float64), np.asarray(index)
    tracked = np.concatenate([track_plans(scene, plans[index == s]) for s, scene in enumerate(scenes)])
    return {
        "v1": v1,
        "v2": v2,
        "scenes": scenes,
        "plans": plans,
        "index": index,
        "names": np.asarray(names),
        "e1": e1,
        "e2": e2,
        "navsim_states": np.asarray(navsim_states, dtype=np.float64),
        "tracked": tracked,
        "scores": score_flat(scenes, plans, index, route_lanes=FIXTURE_ROUTE_LANES),
        "scores_default": score_flat(scenes, plans, index),
    }


def _assert_agreement(ok: np.ndarray, what: str, names: np.ndarray, detail: list | None = None) -> None:
    ok = np.asarray(ok, dtype=bool)
    share = 100.0 * ok.mean()
    bad = np.flatnonzero(~ok)
    listed = [f"{names[i]}{'' if detail is None else ' ' + str(detail[i])}" for i in bad[:10]]
    message = f"{what}: {share:.2f} % of {len(ok)} plans agree with NAVSIM ({len(bad)} differ: {listed})"
    print(message)
    assert ok.mean() >= MIN_AGREEMENT, message


def _expected(rows: list[dict], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in rows])


def test_fixture_size(fixture):
    assert len(fixture["scenes"]) == 64 and len(fixture["plans"]) == 769
    assert fixture["v1"]["comfort_flag_names"] == list(comfort.FLAG_NAMES)


# ----------------------------------------------------------------------------------------------- tracking
def test_tracked_states_match_navsim(fixture):
    """Default tracking (NAVSIM's speed-profile fit, steering and yaw rate 0 at t = 0): x, y, heading, speed."""
    ns, st = fixture["navsim_states"], fixture["tracked"]
    dist = np.hypot(st[..., 0] - ns[..., 0], st[..., 1] - ns[..., 1]).max(axis=1)
    heading = np.abs((st[..., HEADING] - ns[..., 2] + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
    speed = np.abs(st[..., SPEED] - ns[..., 3]).max(axis=1)
    _assert_agreement(dist <= POSE_TOLERANCE, "tracked positions within 1 cm", fixture["names"], dist.round(4).tolist())
    _assert_agreement((heading <= 1e-3) & (speed <= 1e-3), "tracked heading and speed within 1e-3", fixture["names"])


def test_final_pose_matches_navsim(fixture):
    final = np.array([e["final_pose_navsim"] for e in fixture["e1"]])
    dist = np.hypot(*(fixture["tracked"][:, -1, :2] - final[:, :2]).T)
    _assert_agreement(dist <= POSE_TOLERANCE, "final pose (NAVSIM v1.1)", fixture["names"], dist.round(4).tolist())
    final2 = np.array([e["final_pose_navsim"] for e in fixture["e2"]])
    dist2 = np.hypot(*(fixture["tracked"][:, -1, :2] - final2[:, :2]).T)
    _assert_agreement(dist2 <= POSE_TOLERANCE, "final pose (NAVSIM v2)", fixture["names"], dist2.round(4).tolist())


def test_final_pose_matches_nuplan_tracker(fixture):
    """Quirk 1 corrected (nuPlan's speed-profile fit) from NAVSIM's initial state: nuPlan's LQRTracker."""
    dist = []
    for s, scene in enumerate(fixture["scenes"]):
        rows = np.flatnonzero(fixture["index"] == s)
        init = initial_state(get_cache(scene), navsim_compat=True)  # speed, acceleration, yaw rate 0, steering 0
        n = len(rows)
        world = scene.plan_to_world(fixture["plans"][rows])
        st = track(world, scene.ego.pose, *(np.full(n, v) for v in init), navsim_compat=False)
        final = np.array([fixture["e1"][i]["final_pose_nuplan"] for i in rows])
        dist.append(np.hypot(*(st[:, -1, :2] - final[:, :2]).T))
    dist = np.concatenate(dist)
    _assert_agreement(dist <= POSE_TOLERANCE, "final pose (nuPlan LQRTracker)", fixture["names"], dist.round(4).tolist())


def test_final_pose_corrected(fixture):
    """``navsim_compat=False``: nuPlan's fit from the scene's yaw rate and the matching steering angle."""
    tracked = np.concatenate(
        [track_plans(scene, fixture["plans"][fixture["index"] == s], navsim_compat=False)
         for s, scene in enumerate(fixture["scenes"])]
    )  # fmt: skip
    final = np.array([e["final_pose_nuplan_corrected"] for e in fixture["e1"]])
    dist = np.hypot(*(tracked[:, -1, :2] - final[:, :2]).T)
    _assert_agreement(dist <= POSE_TOLERANCE, "final pose (corrected)", fixture["names"], dist.round(4).tolist())
    for scene, rec in zip(fixture["scenes"], fixture["v1"]["scenes"], strict=True):
        init = initial_state(get_cache(scene), navsim_compat=False)
        assert init[2:] == pytest.approx([rec["initial_state"]["corrected"][k] for k in ("yaw_rate", "steering")], abs=1e-9)


# ----------------------------------------------------------------------------------------------- NAVSIM v1.1
@pytest.mark.parametrize("key", ["nc", "dac", "ttc", "comfort", "ddc_v1_1"])
def test_v1_1_subscores(fixture, key):
    got, want = fixture["scores"][key], _expected(fixture["e1"], key)
    _assert_agreement(got == want, f"v1.1 {key}", fixture["names"], list(zip(got, want, strict=True)))


def _flags(fixture, version: str) -> np.ndarray:
    st = fixture["tracked"]
    lon, head = st[..., ACCEL], st[..., HEADING]
    if version == "v1_1":
        return comfort.comfort_flags(comfort.comfort_signals(lon, None, head))
    return comfort.comfort_flags(comfort.comfort_signals_v2(lon, None, head, st[..., YAW_RATE], st[..., YAW_ACCEL]))


@pytest.mark.parametrize("version", ["v1_1", "v2"])
def test_comfort_flags(fixture, version):
    flags = _flags(fixture, version)
    want = np.array([e[f"comfort_flags_{version}"] for e in fixture["e1"]], dtype=bool)
    for j, name in enumerate(comfort.FLAG_NAMES):
        _assert_agreement(flags[:, j] == want[:, j], f"{version} comfort flag {name}", fixture["names"])
    if version == "v2":
        got = fixture["scores"]["comfort_v2"]
        _assert_agreement(got == _expected(fixture["e1"], "comfort_v2"), "comfort_v2 (C2, no history)", fixture["names"])


@pytest.mark.parametrize("key, expected", [("ep", "ep_upstream"), ("pdms", "pdms_upstream")])
def test_v1_1_ep_and_pdms(fixture, key, expected):
    """Needs the PDM-Closed reference of docs/scoring.md section 4 (NAVSIM's own, built per scene)."""
    got, want = fixture["scores"][key], _expected(fixture["e1"], expected)
    diff = np.abs(got - want)
    _assert_agreement(diff <= VALUE_TOLERANCE, f"v1.1 {key}", fixture["names"], diff.round(6).tolist())


# ----------------------------------------------------------------------------------------------- NAVSIM v2
@pytest.mark.parametrize(
    "key, expected",
    [("nc_epdms", "nc"), ("dac", "dac"), ("ddc", "ddc"), ("tlc", "tlc"), ("ttc_epdms", "ttc"), ("lk", "lk"), ("hc", "hc")],
)
def test_v2_subscores(fixture, key, expected):
    got, want = fixture["scores"][key], _expected(fixture["e2"], expected)
    _assert_agreement(got == want, f"v2 {expected}", fixture["names"], list(zip(got, want, strict=True)))


def test_v2_single_query_has_no_ec(fixture):
    assert np.all(fixture["scores"]["ec"] == 1.0) and np.all(fixture["scores"]["ec_available"] == 0.0)
    assert np.all(_expected(fixture["e2"], "ec") == 1.0)


def test_v2_human_trajectory_scores(fixture):
    """The human trajectory tracked and scored alone: the human filter's input."""
    for scene, rec in zip(fixture["scenes"], fixture["v2"]["scenes"], strict=True):
        human = get_cache(scene, FIXTURE_ROUTE_LANES).variant(True).human
        assert {k: human[k] for k in rec["human"]} == rec["human"], scene.scene_id


@pytest.mark.parametrize(
    "key, expected",
    [("ep_epdms", "ep"), ("epdms_unfiltered", "epdms_ec_dropped"), ("epdms", "epdms_human_filter_ec_dropped")],
)
def test_v2_ep_and_epdms(fixture, key, expected):
    """Needs the PDM-Closed reference (v2 selection); ``epdms`` has the human filter on and, for a single query,
    EC's weight 0."""
    got, want = fixture["scores"][key], _expected(fixture["e2"], expected)
    diff = np.abs(got - want)
    _assert_agreement(diff <= VALUE_TOLERANCE, f"v2 {key}", fixture["names"], diff.round(6).tolist())


# ----------------------------------------------------------------------------------------------- default route_lanes
#: The keys the default on-route lanes may change: DDC (both rules), the EPDMS multiplied by it, and what rests on
#: PDM-Closed's choice and on the human filter (the reference's and the human's DDC, the starting lane).
ROUTE_DEPENDENT = ("ddc", "ddc_v1_1", "epdms", "epdms_unfiltered", "ep_epdms", "tlc", "ep", "pdms")


def test_default_route_lanes_change_only_route_dependent_keys(fixture):
    """``route_lanes="roadblocks"`` (the default) is a superset of the fixtures' lanes: every key that does not
    read the on-route lanes is unchanged, and DDC never drops (fewer steps count as off route)."""
    assert ROUTE_LANES[0] == "roadblocks"
    listed, wide = fixture["scores"], fixture["scores_default"]
    for key in listed:
        if key not in ROUTE_DEPENDENT:
            np.testing.assert_array_equal(wide[key], listed[key], err_msg=key)
    for key in ("ddc", "ddc_v1_1"):
        assert np.all(wide[key] >= listed[key]), key
    for key, expected, rows in (("ddc", "ddc", fixture["e2"]), ("ddc_v1_1", "ddc_v1_1", fixture["e1"]),
                                ("epdms", "epdms_human_filter_ec_dropped", fixture["e2"])):  # fmt: skip
        share = np.mean(np.abs(wide[key] - _expected(rows, expected)) <= VALUE_TOLERANCE)
        print(f"default route_lanes: {key} agrees with the fixture on {100 * share:.2f} % of {len(rows)} plans")
    changed = wide["ddc"] != listed["ddc"]
    assert changed.any()  # the fixture's lane changes into same-direction lanes
    assert {n.split(":")[1] for n in fixture["names"][changed]} >= {"swerve_left", "swerve_right"}
