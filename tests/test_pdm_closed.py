"""PDM-Closed's reference for EP against NAVSIM's released code (docs/scoring.md section 4).

The fixtures in tests/data/conformance hold scenes with NAVSIM's own PDM-Closed run on them (its 15 proposals,
its choice), 15 stored candidate references with the choice PDM-Closed's selection makes among them, and the
EP / PDMS / EPDMS that NAVSIM v1.1 and v2 give every plan.

The fixtures were made by handing NAVSIM exactly ``scene.route_lane_ids`` as its on-route lanes (which the
starting lane, the red-light obstacles and the selection's DDC read), so the comparisons with them pass
``route_lanes="listed"``; the default, "roadblocks", also counts the same-direction lanes beside the route.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
import rtw_drive
from rtw_drive.scoring import pdm_closed
from rtw_drive.scoring.metrics import progress

DATA = Path(__file__).parent / "data" / "conformance"
TOLERANCE = 1e-6
REQUIRED = 99.5  # per cent of plans
#: The fixtures' on-route lanes: NAVSIM was handed exactly scene.route_lane_ids (tests/data/conformance/README.md).
ROUTE_LANES = "listed"


@pytest.fixture(scope="module")
def v1() -> dict:
    with gzip.open(DATA / "navsim_v1_1.json.gz", "rt") as f:
        return json.load(f)


@pytest.fixture(scope="module")
def v2() -> dict:
    with gzip.open(DATA / "navsim_v2.json.gz", "rt") as f:
        return json.load(f)


@pytest.fixture(scope="module")
def scenes(v1: dict) -> list[rtw_drive.Scene]:
    return [rtw_drive.Scene.from_dict(rec["scene"]) for rec in v1["scenes"]]


def _share(ok: list[bool]) -> float:
    return 100.0 * float(np.mean(ok))


# ------------------------------------------------------------------------------------------ small rules
def test_idm_step():
    # free road: full acceleration up to the target speed, none at it (far leader), clipped braking
    s, v = pdm_closed.idm_step(np.zeros(3), np.array([0.0, 10.0, 10.0]), 10.0, np.array([1e9, 1e9, 5.0]), 0.0, 0.0)
    np.testing.assert_allclose(s, [0.0, 1.0, 1.0])
    np.testing.assert_allclose(v[:2], [0.15, 10.0], atol=1e-9)
    assert v[2] == pytest.approx(10.0 - 0.3)  # -3 m/s^2, clipped
    # the all-zero leader record of the first state: a standing obstacle at the minimum gap
    _, v = pdm_closed.idm_step(np.array([20.0]), np.array([0.6]), 10.0, np.zeros(1), np.zeros(1), np.zeros(1))
    assert v[0] == pytest.approx(0.6 - 0.3)
    # the speed is not clipped at 0: a reversing ego accelerates forward from its negative speed
    s, v = pdm_closed.idm_step(np.zeros(1), np.array([-1.0]), 10.0, np.array([1e9]), 0.0, 0.0)
    assert s[0] == pytest.approx(-0.1) and -1.0 < v[0] < 0.0


def test_ego_progress_rules():
    p = np.array([20.0, 20.0, 10.0, 3.0, 0.0])
    m = np.array([1.0, 0.5, 1.0, 1.0, 0.0])
    ref = np.array([40.0, 40.0, 5.0, 2.0, 40.0])
    # v1.1 scales the plan's own progress by its m (NC = 0.5 halves EP); D <= 5 m gives 1, or 0 where m = 0
    np.testing.assert_allclose(progress.ego_progress_pdms(p, m, ref), [0.5, 0.25, 1.0, 1.0, 0.0])
    np.testing.assert_allclose(progress.ego_progress_pdms(p, m, ref, navsim_compat=False), [0.5, 0.5, 1.0, 1.0, 0.0])
    np.testing.assert_allclose(progress.ego_progress_epdms(p, m, ref), [0.5, 0.5, 1.0, 1.0, 0.0])
    # D = max(m_ref * progress_ref, m_plan * progress_plan): a failed plan does not set D
    np.testing.assert_allclose(progress.ego_progress_epdms([30.0], [0.0], [4.0]), [1.0])
    np.testing.assert_allclose(progress.ego_progress_pdms([30.0], [0.0], [4.0]), [0.0])
    np.testing.assert_allclose(progress.ego_progress_epdms([30.0], [1.0], [12.0]), [1.0])
    # the selection normalises within the group of proposals
    np.testing.assert_allclose(progress.group_progress(np.array([[10.0, 5.0, 30.0]]), np.array([[1, 1, 0]]), "pdms"),
                               [[1.0, 0.5, 0.0]])  # fmt: skip
    np.testing.assert_allclose(progress.group_progress(np.array([[10.0, 5.0, 30.0]]), np.array([[1, 1, 0]]), "epdms"),
                               [[1.0, 0.5, 1.0]])  # fmt: skip
    with pytest.raises(ValueError, match="rule"):
        progress.group_progress(p, m, "v3")


def test_forecast_replaced_every_0_2_s(scenes):
    scene = next(s for s in scenes if s.agents)
    fc = pdm_closed.build_forecast(scene)
    moving = fc.speed > 0
    assert moving.any()
    np.testing.assert_array_equal(fc.centers(1), fc.centers(0))
    np.testing.assert_allclose(fc.centers(3), fc.centers(2))
    np.testing.assert_allclose(fc.centers(2) - fc.centers(0), 0.2 * fc.velocity)
    assert not fc.velocity[~fc.is_agent].any()


# ------------------------------------------------------------------------------------------ against NAVSIM
def conformance(v1: dict, v2: dict, scenes: list[rtw_drive.Scene]) -> dict[str, list[bool]]:
    """Per check, one agreement flag per scene (names ending in "scenes") or per plan (the others)."""
    ok: dict[str, list[bool]] = {}

    def add(key: str, flag) -> None:
        ok.setdefault(key, []).append(bool(flag))

    for rec1, rec2, scene in zip(v1["scenes"], v2["scenes"], scenes, strict=True):
        up1, up2 = rec1["references"]["upstream_pdm_closed"], rec2["reference"]
        mine = pdm_closed.generate_proposals(scene, route_lanes=ROUTE_LANES)
        add("starting lane, scenes", str(mine.starting_lane) == str(up1["starting_lane"]))
        add("speed limit, scenes", abs(mine.speed_limit - up1["max_target_speed"]) < 1e-6)
        err = np.abs(mine.poses - np.array(up1["proposal_poses"]))
        err[..., 2] = np.abs(np.angle(np.exp(1j * err[..., 2])))
        add("15 proposals within 1e-6, scenes", err.max() < 1e-6)
        ref = rtw_drive.scoring.reference_trajectory(scene, route_lanes=ROUTE_LANES)
        for version, up in (("v1.1", up1), ("v2", up2)):
            key = "pdms" if version == "v1.1" else "epdms"
            add(f"{version} choice, scenes", ref.choice[key] == up["choice"])
            add(f"{version} reference poses, scenes", np.allclose(ref.poses(key), up["poses"], atol=1e-6, rtol=0))
        stored = np.array(rec1["references"]["poses"])
        picked = rtw_drive.scoring.reference_trajectory(scene, stored, route_lanes=ROUTE_LANES).choice["pdms"]
        add("choice among the stored references, scenes", picked == rec1["references"]["pdm_closed_choice"])
        plans = np.array([p["poses"] for p in rec1["plans"]])[None]
        own = rtw_drive.score([scene], plans, route_lanes=ROUTE_LANES)
        given = rtw_drive.score([scene], plans, references=[stored], route_lanes=ROUTE_LANES)
        for i, (p1, p2) in enumerate(zip(rec1["plans"], rec2["plans"], strict=True)):
            e1, e2 = p1["expected"], p2["expected"]
            add("EP vs ep_upstream", abs(own["ep"][0, i] - e1["ep_upstream"]) <= TOLERANCE)
            add("PDMS vs pdms_upstream", abs(own["pdms"][0, i] - e1["pdms_upstream"]) <= TOLERANCE)
            add("EP of EPDMS vs v2 ep", abs(own["ep_epdms"][0, i] - e2["ep"]) <= TOLERANCE)
            add("EP vs ep_pdm_closed (given references)", abs(given["ep"][0, i] - e1["ep_pdm_closed"]) <= TOLERANCE)
            add("PDMS vs pdms_pdm_closed (given references)", abs(given["pdms"][0, i] - e1["pdms_pdm_closed"]) <= TOLERANCE)
    return ok


@pytest.fixture(scope="module")
def figures(v1, v2, scenes) -> dict[str, list[bool]]:
    return conformance(v1, v2, scenes)


def _check(figures: dict[str, list[bool]], keys: list[str], required: float = REQUIRED) -> None:
    msg = ", ".join(f"{k}: {_share(figures[k]):.2f} % of {len(figures[k])}" for k in keys)
    assert all(_share(figures[k]) >= required for k in keys), msg


def test_proposals_match_navsim(figures):
    _check(figures, ["starting lane, scenes", "speed limit, scenes", "15 proposals within 1e-6, scenes"], 100.0)


def test_choice_matches_navsim(figures):
    keys = ["v1.1 choice, scenes", "v2 choice, scenes", "v1.1 reference poses, scenes", "v2 reference poses, scenes"]
    _check(figures, keys)


def test_selection_on_stored_references(figures):
    _check(figures, ["choice among the stored references, scenes", "EP vs ep_pdm_closed (given references)",
                     "PDMS vs pdms_pdm_closed (given references)"])  # fmt: skip


def test_ep_matches_navsim_own_reference(figures):
    _check(figures, ["EP vs ep_upstream", "PDMS vs pdms_upstream", "EP of EPDMS vs v2 ep"])


def test_given_references(scenes):
    scene = scenes[0]
    own = rtw_drive.scoring.reference_trajectory(scene)
    plans = scene.human_plan[None, None]
    # the reference PDM-Closed picks, given alone, scores the same as the scene's own
    single = own.poses("pdms")
    a = rtw_drive.score([scene], plans)
    b = rtw_drive.score([scene], plans, references=[single])
    assert b["ep"][0, 0] == pytest.approx(a["ep"][0, 0], abs=1e-12)
    # a standing reference makes no progress: D is the plan's own, EP = 1
    standing = np.repeat(single[:1], 41, axis=0)
    c = rtw_drive.score([scene], plans, references=[standing])
    assert c["ep"][0, 0] == 1.0
    # None keeps the scene's own reference
    d = rtw_drive.score([scene], plans, references=[None])
    assert d["ep"][0, 0] == a["ep"][0, 0]
    with pytest.raises(ValueError, match="references"):
        rtw_drive.score([scene], plans, references=[np.zeros((15, 40, 3))])
    with pytest.raises(ValueError, match="references"):
        rtw_drive.score([scene], plans, references=[])


if __name__ == "__main__":  # the conformance figures of docs/scoring.md section 4
    with gzip.open(DATA / "navsim_v1_1.json.gz", "rt") as f1, gzip.open(DATA / "navsim_v2.json.gz", "rt") as f2:
        fix1, fix2 = json.load(f1), json.load(f2)
    for key, flags in conformance(fix1, fix2, [rtw_drive.Scene.from_dict(r["scene"]) for r in fix1["scenes"]]).items():
        unit = "" if key.endswith("scenes") else ", plans"
        print(f"{key + unit:50s} {_share(flags):7.2f} % of {len(flags)}")
