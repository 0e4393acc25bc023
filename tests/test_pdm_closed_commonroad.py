"""EP's PDM-Closed reference on a real CommonRoad query whose route runs back over itself (docs/scoring.md section 4).

``tests/data/commonroad/USA_Peach-4_8_T-1.xml``, the query of ego 566 at step 15 (a signalised intersection):
the route centreline enters the straight-on connector for 5.5 m, returns to the stop line and takes the right
turn, so three of its segments overlap there. PDM-Closed's reference ends on that overlap. A point's progress
is the arc length of its nearest centreline point, the one nearest the line's start where several are equally
near (GEOS's definition); shapely's answer for an exact tie between a segment and its reversed copy depends on
rounding, and here it put the reference 8.5 m further (EP's normaliser 30.42 m instead of 21.90 m).

Expected values: NAVSIM v1.1's released code on this query (issue 19's hidden-scene oracle check), given to three
decimals: EP 1.0 (human plan), 0.493 (hard brake, 8 m/s^2), 0.478 (the zero plan). Before the fix rtw_drive gave
0.754, 0.355 and 0.344, every sub-score already equal.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import rtw_drive
import shapely
from rtw_drive import testing
from rtw_drive.scoring import reference_trajectory
from rtw_drive.scoring.arc_length import first_nearest_arc, locate_on_line
from rtw_drive.scoring.pdm_closed import proposal_paths
from rtw_drive.scoring.reference.api import reference_score_batch
from rtw_drive.scoring.reference.map import line_position

PEACH = Path(__file__).parent / "data" / "commonroad" / "USA_Peach-4_8_T-1.xml"
QUERY = "USA_Peach-4_8_T-1/ego566/t15"
#: NAVSIM v1.1's EP for the human, hard-brake and zero plans, and the precision they were given with.
NAVSIM_EP = np.array([1.0, 0.493, 0.478])
NAVSIM_DIGITS = 5e-4
PLANS = ("human", "hard_brake", "zero")

#: A route that returns over its last segment and leaves along a slightly different one (the query's, shortened).
ZIGZAG = np.array([[-4.12805, 41.7463], [-4.9965, 26.71095], [-5.32155, 21.1851], [-4.9965, 26.71095], [-5.3445, 21.2211],
                   [-5.8864, 19.0822]])  # fmt: skip


@pytest.fixture(scope="module")
def scene() -> rtw_drive.Scene:
    pytest.importorskip("commonroad")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenes = rtw_drive.load_commonroad(PEACH)
    return next(s for s in scenes if s.scene_id == QUERY)


def _plans(scene: rtw_drive.Scene) -> np.ndarray:
    return np.stack([scene.human_plan, testing.hard_brake_plan(scene), np.zeros((8, 3))])


# ------------------------------------------------------------------------------------------ the projection rule
def test_ties_go_to_the_first_segment():
    line = shapely.LineString(ZIGZAG)
    assert not shapely.is_simple(line)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ZIGZAG, axis=0).T))])
    # on the first overlap: segment 1 and its reversed copy (segment 2) are equally near; segment 1 is first
    p = np.array([-5.063, 25.434])
    seg = ZIGZAG[2] - ZIGZAG[1]  # p lies 8.6 mm off it
    expected = arc[1] + float(np.dot(p - ZIGZAG[1], seg) / np.linalg.norm(seg))
    for value in (locate_on_line(line, p), first_nearest_arc(ZIGZAG, p), line_position(line, *p)):
        assert float(value) == pytest.approx(expected, abs=1e-9)
    assert expected < arc[2]  # not on the way back (arc[2] ... arc[3]), where shapely's rounding puts it
    # a shared vertex, the start and a point beyond the end
    pts = np.array([ZIGZAG[0], [-5.9, 18.0], [-3.0, 60.0]])
    np.testing.assert_allclose(locate_on_line(line, pts), [0.0, arc[-1], 0.0], atol=1e-9)


def test_projection_matches_shapely_off_ties():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-12.0, 15.0], [4.0, 45.0], size=(400, 2))
    simple = shapely.LineString(ZIGZAG[:3])
    geos = shapely.line_locate_point(simple, shapely.points(pts))
    np.testing.assert_allclose(locate_on_line(simple, pts), geos, atol=1e-9)
    np.testing.assert_allclose(first_nearest_arc(ZIGZAG[:3], pts), geos, atol=1e-9)
    # on the zig-zag line the rule differs from shapely only where two segments are equally near
    line = shapely.LineString(ZIGZAG)
    ours, geos = locate_on_line(line, pts), shapely.line_locate_point(line, shapely.points(pts))
    differ = np.abs(ours - geos) > 1e-9
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ZIGZAG, axis=0).T))])
    assert np.all(ours[differ] < geos[differ])
    assert np.all((arc[1] <= ours[differ]) & (ours[differ] <= arc[2]) & (geos[differ] <= arc[3]))
    d_ours = shapely.distance(line.interpolate(ours[differ]), shapely.points(pts[differ]))
    d_geos = shapely.distance(line.interpolate(geos[differ]), shapely.points(pts[differ]))
    np.testing.assert_allclose(d_ours, d_geos, atol=1e-9)
    # an array of lines broadcasts like shapely's function
    both = locate_on_line(np.array([simple, line], dtype=object)[:, None], pts[None, :3])
    np.testing.assert_allclose(both, [locate_on_line(simple, pts[:3]), locate_on_line(line, pts[:3])])


# ------------------------------------------------------------------------------------------ the CommonRoad query
def test_query_route_runs_back_over_itself(scene):
    route = np.asarray(scene.route_centerline)
    assert not shapely.is_simple(shapely.LineString(route))
    paths = proposal_paths(scene)
    assert not paths[0].simple  # the centreline (the offset paths need not overlap themselves)
    # the reference's last box centre lies on the overlap: its progress is on the way in, not on the way back
    centre = np.array([-5.063, 25.434])
    assert float(paths[0].project(centre[None])[0]) == pytest.approx(float(locate_on_line(paths[0].line, centre)))
    assert float(paths[0].project(centre[None])[0]) < 60.68  # the route's arc length at the turn-back point


@pytest.mark.parametrize("route_lanes", ["listed", "roadblocks"])
def test_query_ep_matches_navsim(scene, route_lanes):
    scores = rtw_drive.score([scene], _plans(scene)[None], route_lanes=route_lanes)
    np.testing.assert_allclose(scores["ep"][0], NAVSIM_EP, atol=NAVSIM_DIGITS, err_msg=str(PLANS))
    assert scores["ep"][0, 0] == pytest.approx(1.0, abs=1e-12)
    # the sub-scores, unchanged by the fix (they agreed with NAVSIM before it)
    for key, expected in {"nc": [1, 1, 1], "dac": [1, 1, 1], "ttc": [0, 1, 1], "comfort": [1, 0, 0]}.items():
        np.testing.assert_array_equal(scores[key][0], expected, err_msg=key)
    expected_pdms = (5.0 * NAVSIM_EP + 5.0 * np.array([0, 1, 1]) + 2.0 * np.array([1, 0, 0])) / 12.0
    np.testing.assert_allclose(scores["pdms"][0], expected_pdms, atol=5.0 / 12.0 * NAVSIM_DIGITS)


def test_query_reference(scene):
    ref = reference_trajectory(scene, route_lanes="listed")
    assert ref.starting_lane == 43343 and ref.speed_limit == pytest.approx(15.6464)
    assert ref.choice["pdms"] == 0  # the slowest centreline proposal (0.2 x the limit)
    # EP's normaliser: the progress of the tracked reference, 21.90 m (NAVSIM's, from its EP values: 21.89 ... 21.93)
    scores = rtw_drive.score([scene], _plans(scene)[None], route_lanes="listed")
    d = scores["progress"][0, 1:] / scores["ep"][0, 1:]
    np.testing.assert_allclose(d, 21.9043, atol=1e-3)


def test_query_reference_scorer_agrees(scene):
    plans = _plans(scene)
    fast = rtw_drive.score([scene], plans[None], route_lanes="listed")
    rows = reference_score_batch(scene, plans, route_lanes="listed")
    for key in ("ep", "pdms", "epdms"):
        np.testing.assert_allclose([r[key] for r in rows], fast[key][0], atol=1e-6, err_msg=key)
