"""Bad input: wrong plan shapes, NaN / inf plans, unknown options and suites (issue 2, "Bad input")."""

import re

import numpy as np
import pytest
import rtw_drive
from rtw_drive.scoring import SCORE_KEYS, score_flat
from rtw_drive.scoring.reference import reference_score, reference_score_batch
from rtw_drive.testing import constant_accel_plan, constant_velocity_plan, straight_road


@pytest.fixture(scope="module")
def scene():
    return straight_road(ego_speed=10.0)


@pytest.mark.parametrize("shape", [(1, 2, 7, 3), (1, 2, 8, 2), (1, 8, 3), (2, 1, 8, 3), (8, 3)])
def test_score_wrong_plan_shape(scene, shape):
    with pytest.raises(ValueError, match=re.escape("(S, G, 8, 3)")) as info:
        rtw_drive.score([scene], np.zeros(shape))
    assert str(shape) in str(info.value)  # it also says what it got


@pytest.mark.parametrize("shape", [(2, 7, 3), (8, 3), (2, 8, 4)])
def test_score_flat_wrong_plan_shape(scene, shape):
    with pytest.raises(ValueError, match=re.escape("(N, 8, 3)")):
        score_flat([scene], np.zeros(shape), np.zeros(shape[0], dtype=np.int64))


def test_score_flat_wrong_scene_index(scene):
    with pytest.raises(ValueError, match="scene_index"):
        score_flat([scene], np.zeros((2, 8, 3)), np.array([0, 1]))


@pytest.mark.parametrize("shape", [(7, 3), (8, 2), (1, 8, 3)])
def test_reference_wrong_plan_shape(scene, shape):
    with pytest.raises(ValueError, match=re.escape("(8, 3)")):
        reference_score(scene, np.zeros(shape))


def test_reference_batch_wrong_plan_shape(scene):
    with pytest.raises(ValueError, match=re.escape("(G, 8, 3)")):
        reference_score_batch(scene, np.zeros((8, 3)))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_plan_raises_by_default(scene, bad):
    plans = np.stack([constant_velocity_plan(10.0), constant_velocity_plan(10.0)])[None]
    plans[0, 1, 4, 1] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        rtw_drive.score([scene], plans)
    with pytest.raises(ValueError, match="NaN or inf"):
        reference_score(scene, plans[0, 1])


def test_non_finite_plan_scores_zero_on_request(scene):
    good = constant_accel_plan(10.0, -1.0)
    plans = np.stack([good, good, good])[None]
    plans[0, 1, 0, 0] = np.nan
    plans[0, 2, 7, 2] = np.inf
    out = rtw_drive.score([scene], plans, on_invalid="zero")
    assert out["invalid"].tolist() == [[0.0, 1.0, 1.0]]
    for key in SCORE_KEYS:
        assert out[key][0, 1] == out[key][0, 2] == 0.0, key
    for key in ("collision_1s", "collision_2s", "collision_3s"):
        assert out[key][0, 1] == 1.0, key
    # the valid plan in the same batch is scored as if it were alone
    alone = rtw_drive.score([scene], good[None, None])
    for key in rtw_drive.METRIC_KEYS:
        assert out[key][0, 0] == alone[key][0, 0], key
    assert alone["invalid"][0, 0] == 0.0


def test_unknown_on_invalid(scene):
    with pytest.raises(ValueError, match=re.escape("['raise', 'zero']")):
        rtw_drive.score([scene], np.zeros((1, 1, 8, 3)), on_invalid="ignore")


def test_unknown_suite_lists_the_suites():
    for call in (lambda: rtw_drive.make_scenes("navmini", [0]), lambda: rtw_drive.suite_seeds("navmini")):
        with pytest.raises(ValueError, match="navmini") as info:
            call()
        for suite in rtw_drive.SUITES:
            assert suite in str(info.value)


def test_score_takes_one_scene(scene):
    """Issue 12 item 11: ``score(scene, plans)`` with one Scene and (G, 8, 3) plans gives (G,) arrays."""
    plans = np.stack([constant_velocity_plan(10.0), constant_accel_plan(10.0, -2.0)])
    one = rtw_drive.score(scene, plans)
    many = rtw_drive.score([scene], plans[None])
    assert set(one) == set(many)
    for key in many:
        assert one[key].shape == (2,), key
        np.testing.assert_array_equal(one[key], many[key][0], err_msg=key)
    with pytest.raises(ValueError, match=re.escape("(G, 8, 3)")):
        rtw_drive.score(scene, plans[None])


@pytest.mark.parametrize("bad", [None, 1, "yes"])
def test_navsim_compat_must_be_a_bool(scene, bad):
    with pytest.raises(ValueError, match="navsim_compat"):
        rtw_drive.score([scene], np.zeros((1, 1, 8, 3)), navsim_compat=bad)
    with pytest.raises(ValueError, match="navsim_compat"):
        rtw_drive.Scorer(navsim_compat=bad)
