"""The reference scorer (``rtw_drive.scoring.reference``) against NAVSIM's and nuPlan's released code.

The fixtures in ``tests/data/conformance`` (see the README there) hold 64 scenes, 769 plans and the values that
NAVSIM v1.1, NAVSIM v2 (main) and nuPlan computed on them. Thresholds as in issue 9: each sub-score equal on at
least 99.5 % of the plans, EP / PDMS / EPDMS within 1e-6, tracked poses within 1 cm.

The reference is slow (about 2 s per scene here), so the default run checks a fixed subset of 15 scenes
(:data:`SUBSET`, 181 plans): the four hand-built scenes (an agent pulling out from standstill, a cone inside
the ego box at t = 0, a reversing ego with a parked car ahead, a cone in the lane), one generated scene of
each family (lead braking, crosswalk, the three intersection turns, static obstacle, merge, cut-in, slower car
beside) and the two navhard scenes whose PDM-Closed proposals need NAVSIM's shared leader record
(docs/scoring.md section 4). Every scene carries every plan kind (``reverse_2mps`` only exists in the
reversing scene). ``RTW_CONFORMANCE_ALL=1`` runs all 64 scenes (a few minutes on one core);
``RTW_CONFORMANCE_DIR`` points at another copy of the fixtures.

The fixtures were made by handing NAVSIM exactly ``scene.route_lane_ids`` as its on-route lanes, so every call
here passes ``route_lanes="listed"`` (the default, "roadblocks", also counts the same-direction lanes beside the
route, as NAVSIM does on its own maps; tests/test_conformance.py checks what that changes).
"""

import gzip
import json
import os
from pathlib import Path

import numpy as np
import pytest
import rtw_drive
from rtw_drive.scoring.reference import (
    comfort_flags_v1,
    comfort_flags_v2,
    pdm_closed,
    reference_score_batch,
    track,
    track_plan,
)
from rtw_drive.scoring.reference.map import SceneMap
from rtw_drive.scoring.reference.tracking import ego_start, plan_reference

DATA = Path(os.environ.get("RTW_CONFORMANCE_DIR", Path(__file__).parent / "data" / "conformance"))  #: where the fixtures are
SUBSET = (
    "conformance/pull_out_from_standstill",
    "conformance/cone_inside_ego_at_t0",
    "conformance/reversing_parked_car_ahead",
    "conformance/cone_in_lane_ahead",
    "train/000000",  # road_lead_braking
    "train/000002",  # crosswalk
    "train/000007",  # intersection_left
    "train/000008",  # intersection_right (PDM-Closed picks the slowest proposal)
    "train/000013",  # intersection_straight
    "train/000011",  # static_obstacle (PDM-Closed swerves left)
    "train/000012",  # merge
    "train/000019",  # road_cut_in
    "train/000025",  # road_slower_beside
    "navhard/000108",  # crosswalk: the leader record carries a speed over (proposals 10-14)
    "navhard/000110",  # intersection_left: the same (proposal 14)
)
ALL = os.environ.get("RTW_CONFORMANCE_ALL", "") == "1"
MIN_SHARE = 0.995
SCORE_TOL = 1e-6
POSE_TOL = 0.01
V1_KEYS = ("nc", "dac", "ttc", "comfort")
V2_KEYS = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc")
V2_NAMES = {"nc": "nc_epdms", "ttc": "ttc_epdms"}  # the reference's key of each v2 sub-score where it differs
#: The fixtures' on-route lanes: NAVSIM was handed exactly scene.route_lane_ids (tests/data/conformance/README.md).
ROUTE_LANES = "listed"


def _load(name: str) -> dict:
    path = DATA / name
    if not path.exists():
        raise FileNotFoundError(f"{path}: the conformance fixture is missing (see tests/data/conformance/README.md)")
    with gzip.open(path, "rt") as f:
        return json.load(f)


@pytest.fixture(scope="module")
def cases() -> list[dict]:
    """Per plan: the scene id, the plan name, what the reference computed and what upstream computed."""
    v1, v2 = _load("navsim_v1_1.json.gz"), _load("navsim_v2.json.gz")
    out = []
    for s1, s2 in zip(v1["scenes"], v2["scenes"], strict=True):
        scene = rtw_drive.Scene.from_dict(s1["scene"])
        if not ALL and scene.scene_id not in SUBSET:
            continue
        m = SceneMap(scene, ROUTE_LANES)
        refs = s1["references"]
        stored = np.asarray(refs["poses"])
        closed = {version: pdm_closed(scene, version, m=m) for version in ("pdms", "epdms")}
        plans = np.asarray([p["poses"] for p in s1["plans"]])
        scores = reference_score_batch(scene, plans, references={v: c.poses for v, c in closed.items()},
                                       route_lanes=ROUTE_LANES)  # fmt: skip
        # PDM-Closed's selection alone, among the 15 stored proposals (v1.1)
        given = reference_score_batch(scene, plans, references={"pdms": stored, "epdms": closed["epdms"].poses},
                                      route_lanes=ROUTE_LANES)  # fmt: skip
        scene_case = {
            "scene": scene.scene_id,
            "closed": closed,
            "selection_on_stored": pdm_closed(scene, "pdms", proposals=stored, m=m).choice,
            "upstream": refs["upstream_pdm_closed"],
            "stored_choice": refs["pdm_closed_choice"],
            "v2_choice": s2["reference"]["choice"],
        }
        for p1, p2, sc, gv in zip(s1["plans"], s2["plans"], scores, given, strict=True):
            states = track_plan(scene, p1["poses"])
            nuplan = track(plan_reference(scene, p1["poses"]), ego_start(scene), navsim_compat=False)
            corrected = track_plan(scene, p1["poses"], navsim_compat=False)
            out.append(
                {
                    **scene_case,
                    "plan": p1["name"],
                    "scores": sc,
                    "given": gv,
                    "states": states,
                    "final_nuplan": nuplan[-1, :3],
                    "final_corrected": corrected[-1, :3],
                    "flags_v1": comfort_flags_v1(states),
                    "flags_v2": comfort_flags_v2(states),
                    "v1": p1["expected"],
                    "v2": p2["expected"],
                    "navsim_states": np.asarray(p1["navsim_states"]),
                }
            )
    return out


def _assert_share(cases: list[dict], ok: list[bool], what: str) -> None:
    """At least 99.5 % of the cases agree; the message lists the first disagreements."""
    bad = [f"{c['scene']}/{c['plan']}" for c, good in zip(cases, ok, strict=True) if not good]
    share = 1.0 - len(bad) / len(ok)
    assert share >= MIN_SHARE, f"{what}: {len(bad)} of {len(ok)} disagree ({100 * share:.1f} % agree), e.g. {bad[:5]}"


def test_subset_covers_the_hand_built_scenes_and_every_plan_kind(cases):
    scenes = {c["scene"] for c in cases}
    assert {s for s in SUBSET if s.startswith("conformance/")} <= scenes
    assert {c["plan"] for c in cases} >= {
        "human", "perturbed0", "perturbed1", "perturbed2", "hard_brake", "accelerate", "swerve_left",
        "swerve_right", "zero", "const_vel", "random_arc", "at_agent", "reverse_2mps",
    }  # fmt: skip
    assert len(cases) >= (769 if ALL else 180)


def test_tracked_states_match_navsim(cases):
    # x, y (1 cm), heading and speed of all 41 states; the fixture's acceleration column is not filled
    ok = []
    for c in cases:
        ours, theirs = c["states"], c["navsim_states"]
        err = np.hypot(*(ours[:, :2] - theirs[:, :2]).T).max()
        dh = np.abs(np.angle(np.exp(1j * (ours[:, 2] - theirs[:, 2])))).max()
        ok.append(err <= POSE_TOL and dh <= 1e-4 and np.abs(ours[:, 3] - theirs[:, 3]).max() <= 1e-3)
    _assert_share(cases, ok, "tracked states")


FINAL_POSES = [("final_pose_nuplan", "final_nuplan"), ("final_pose_nuplan_corrected", "final_corrected")]


@pytest.mark.parametrize("key, column", FINAL_POSES)
def test_final_poses_match_nuplan(cases, key, column):
    # nuPlan's LQRTracker: quirk 1 corrected (from NAVSIM's initial state), then quirks 1 and 3 corrected
    ok = [np.hypot(*(c[column][:2] - np.asarray(c["v1"][key][:2]))) <= POSE_TOL for c in cases]
    _assert_share(cases, ok, key)


@pytest.mark.parametrize("key", V1_KEYS)
def test_v1_subscores(cases, key):
    _assert_share(cases, [c["scores"][key] == c["v1"][key] for c in cases], f"v1.1 {key}")


def test_v1_ddc(cases):
    _assert_share(cases, [c["scores"]["ddc_v1_1"] == c["v1"]["ddc_v1_1"] for c in cases], "v1.1 ddc")


@pytest.mark.parametrize("version, key", [("v1", "flags_v1"), ("v2", "flags_v2")])
def test_comfort_flags(cases, version, key):
    name = "comfort_flags_v1_1" if version == "v1" else "comfort_flags_v2"
    _assert_share(cases, [c[key] == c["v1"][name] for c in cases], name)


@pytest.mark.parametrize(
    "ours, theirs, source",
    [
        ("ep", "ep_upstream", "scores"),
        ("pdms", "pdms_upstream", "scores"),
        ("ep", "ep_pdm_closed", "given"),
        ("pdms", "pdms_pdm_closed", "given"),
    ],
)
def test_ep_and_pdms(cases, ours, theirs, source):
    # scores: with our PDM-Closed's reference; given: with the one PDM-Closed's selection picks among the 15
    # stored proposals
    ok = [abs(c[source][ours] - c["v1"][theirs]) <= SCORE_TOL for c in cases]
    _assert_share(cases, ok, f"{ours} vs {theirs}")


@pytest.mark.parametrize("key", V2_KEYS)
def test_v2_subscores(cases, key):
    _assert_share(cases, [c["scores"][V2_NAMES.get(key, key)] == c["v2"][key] for c in cases], f"v2 {key}")


@pytest.mark.parametrize("ours, theirs", [("ep_epdms", "ep"), ("epdms", "epdms_human_filter_ec_dropped")])
def test_v2_ep_and_epdms(cases, ours, theirs):
    _assert_share(cases, [abs(c["scores"][ours] - c["v2"][theirs]) <= SCORE_TOL for c in cases], f"{ours} vs {theirs}")


def test_epdms_with_ec_as_upstream_aggregates_it(cases):
    # with an (unavailable) EC counted as 1 out of 16, the unfiltered sum is upstream's epdms
    for c in cases:
        s = c["scores"]
        sub = {"ep": s["ep_epdms"], "ttc": s["ttc_epdms"], "lk": s["lk"], "hc": s["hc"], "ec": 1.0}
        mult = s["nc_epdms"] * s["dac"] * s["ddc"] * s["tlc"]
        value = mult * (5 * sub["ep"] + 5 * sub["ttc"] + 2 * sub["lk"] + 2 * sub["hc"] + 2 * sub["ec"]) / 16
        assert abs(value - c["v2"]["epdms"]) <= SCORE_TOL, (c["scene"], c["plan"])


def _scene_cases(cases):
    return list({c["scene"]: c for c in cases}.values())


def test_pdm_closed_matches_upstream(cases):
    # NAVSIM's own PDM-Closed on each scene: starting lane, speed limit, the 15 proposals, the v1.1 and v2 choices;
    # and its selection alone run on the 15 stored proposals
    for c in _scene_cases(cases):
        up, ours = c["upstream"], c["closed"]["pdms"]
        assert str(ours.starting_lane) == up["starting_lane"], c["scene"]
        assert ours.speed_limit == pytest.approx(up["max_target_speed"], abs=1e-6), c["scene"]
        proposals_err = np.abs(ours.proposals[..., :2] - np.asarray(up["proposal_poses"])[..., :2]).max()
        assert proposals_err <= POSE_TOL, (c["scene"], proposals_err)
        assert ours.choice == up["choice"], c["scene"]
        assert np.abs(ours.poses[:, :2] - np.asarray(up["poses"])[:, :2]).max() <= POSE_TOL, c["scene"]
        assert c["closed"]["epdms"].choice == c["v2_choice"], c["scene"]
        assert c["selection_on_stored"] == c["stored_choice"], c["scene"]
