"""Tests of the Run / Walk / mixed planning rewards (sb3_rtw.rewards)."""

from __future__ import annotations

import functools
from collections.abc import Iterator, Mapping

import numpy as np
import pytest
import rtw_drive

from sb3_rtw import rewards
from sb3_rtw.rewards import (
    METRIC_KEYS,
    WALK_PRESETS,
    TotalReward,
    endpoint_reward,
    get_reward,
    mixed_planning_reward,
    register_reward,
    reward_gate_terms,
    run_planning_reward,
    safety_gate,
    total_reward,
    walk_planning_reward,
)


def make_metrics(**overrides: float) -> dict[str, float]:
    metrics = {key: 1.0 for key in METRIC_KEYS}
    metrics.update(endpoint_l1=0.0, pdms=0.9)
    metrics.update(overrides)
    return metrics


class RecordingMapping(Mapping):
    """A metrics mapping that records which keys were read."""

    def __init__(self, data: dict[str, float]) -> None:
        self.data = data
        self.read: set[str] = set()

    def __getitem__(self, key: str) -> float:
        self.read.add(key)
        return self.data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.data)

    def __len__(self) -> int:
        return len(self.data)


def test_metric_keys_match_the_contract():
    assert METRIC_KEYS == rtw_drive.METRIC_KEYS


@pytest.mark.parametrize(
    ("d_e", "expected"),
    [(0.0, 1.0), (19.99, 1.0), (20.0, 0.8), (29.99, 0.8), (30.0, 0.6), (59.99, 0.2), (60.0, 0.0), (75.0, 0.0), (1e6, 0.0)],
)
def test_endpoint_reward_table(d_e, expected):
    value = endpoint_reward(d_e, delta=10.0, eta=0.2)
    assert isinstance(value, float)
    assert value == pytest.approx(expected, abs=1e-12)


def test_endpoint_reward_vectorised_and_bounds():
    d = np.array([[0.0, 19.99, 20.0], [29.99, 30.0, np.inf]])
    values = endpoint_reward(d)
    assert values.shape == (2, 3)
    np.testing.assert_allclose(values, [[1.0, 1.0, 0.8], [0.8, 0.6, 0.0]], atol=1e-12)
    np.testing.assert_allclose(values, np.vectorize(endpoint_reward)(d), atol=1e-12)
    # eta = 0.3: K = floor(1 / 0.3) = 3, so the reward never goes below 1 - 0.9 = 0.1
    assert endpoint_reward(1e9, delta=10.0, eta=0.3) == pytest.approx(0.1)
    # the step scales with delta: within 2 delta full reward, then eta less per delta
    assert endpoint_reward(9.99, delta=5.0) == pytest.approx(1.0)
    assert endpoint_reward(10.0, delta=5.0) == pytest.approx(0.8)
    assert endpoint_reward(np.float32(15.0), delta=5.0) == pytest.approx(0.6)


@pytest.mark.parametrize(
    ("delta", "eta"), [(0.0, 0.2), (-1.0, 0.2), (float("nan"), 0.2), (10.0, 0.0), (10.0, 1.0), (10.0, -0.1)]
)
def test_endpoint_reward_bad_parameters(delta, eta):
    with pytest.raises(ValueError, match="delta" if not delta > 0 else "eta"):
        endpoint_reward(5.0, delta=delta, eta=eta)
    with pytest.raises(ValueError):
        walk_planning_reward(make_metrics(), delta=delta, eta=eta)
    with pytest.raises(ValueError):
        get_reward("walk", delta=delta, eta=eta)


def test_endpoint_reward_bad_distances():
    with pytest.raises(ValueError, match="NaN"):
        endpoint_reward(np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match=">= 0"):
        endpoint_reward(-1.0)


def test_run_reward_is_pdms():
    assert run_planning_reward(make_metrics(pdms=0.37)) == pytest.approx(0.37)
    pdms = np.array([[0.1, 0.5], [0.0, 1.0]])
    np.testing.assert_allclose(run_planning_reward(make_metrics(pdms=pdms)), pdms)


def test_walk_reward_default_is_nc_plus_dac_plus_endpoint():
    assert walk_planning_reward(make_metrics(endpoint_l1=0.0)) == pytest.approx(3.0)
    assert walk_planning_reward(make_metrics(endpoint_l1=25.0)) == pytest.approx(2.8)
    # NC = 0.5 (static object) passes the gate (> 0) and counts half
    assert walk_planning_reward(make_metrics(nc=0.5, endpoint_l1=35.0)) == pytest.approx(0.5 + 1.0 + 0.6)
    # other sub-scores do not enter the default Walk reward
    assert walk_planning_reward(make_metrics(ep=0.0, ttc=0.0, comfort=0.0, pdms=0.0)) == pytest.approx(3.0)


@pytest.mark.parametrize("failed", ["nc", "dac"])
def test_gate_zeroes_the_whole_planning_reward(failed):
    metrics = make_metrics(**{failed: 0.0}, endpoint_l1=0.0)  # a perfect endpoint, but unsafe
    assert walk_planning_reward(metrics) == 0.0
    assert safety_gate(metrics) == 0.0
    assert mixed_planning_reward(metrics, run_weight=0.0, walk_weight=1.0) == 0.0


def test_gate_vectorised():
    nc = np.array([[1.0, 0.0, 0.5], [1.0, 1.0, 0.0]])
    dac = np.array([[1.0, 1.0, 1.0], [0.0, 1.0, 1.0]])
    d = np.array([[0.0, 0.0, 20.0], [0.0, 45.0, 0.0]])
    values = walk_planning_reward(make_metrics(nc=nc, dac=dac, endpoint_l1=d))
    np.testing.assert_allclose(values, [[3.0, 0.0, 2.3], [0.0, 2.4, 0.0]])
    # array metrics give the same as the scalar function applied per plan
    for i in range(2):
        for j in range(3):
            scalar = walk_planning_reward(make_metrics(nc=nc[i, j], dac=dac[i, j], endpoint_l1=d[i, j]))
            assert values[i, j] == pytest.approx(scalar)


def test_ablation_presets():
    unsafe_ttc = make_metrics(ttc=0.0, endpoint_l1=0.0)
    safe = make_metrics(endpoint_l1=0.0)
    assert set(WALK_PRESETS) == {"walk_dac", "walk_dac_nc", "walk_dac_nc_ttc", "walk_released"}
    # DAC only: DAC + R_end (range [0, 2]); gate stays NC, DAC
    assert get_reward("walk_dac")(safe) == pytest.approx(2.0)
    assert get_reward("walk_dac")(make_metrics(nc=0.0)) == 0.0
    # DAC + NC (the default)
    assert get_reward("walk_dac_nc")(safe) == pytest.approx(walk_planning_reward(safe)) == pytest.approx(3.0)
    # DAC + NC + TTC
    assert get_reward("walk_dac_nc_ttc")(safe) == pytest.approx(4.0)
    assert get_reward("walk_dac_nc_ttc")(unsafe_ttc) == pytest.approx(3.0)
    # the released implementation's gate also requires TTC > 0
    assert get_reward("walk_released")(safe) == pytest.approx(3.0)
    assert get_reward("walk_released")(unsafe_ttc) == 0.0
    assert walk_planning_reward(unsafe_ttc) == pytest.approx(3.0)
    # one argument away: the presets are keyword sets of walk_planning_reward
    for name, kwargs in WALK_PRESETS.items():
        assert get_reward(name)(unsafe_ttc) == pytest.approx(walk_planning_reward(unsafe_ttc, **kwargs))
        assert get_reward(name).gate_terms == kwargs["gate_terms"]
    assert walk_planning_reward(unsafe_ttc, safety_terms=("dac",)) == pytest.approx(2.0)


def test_mixed_reward():
    metrics = make_metrics(pdms=0.6, endpoint_l1=25.0)
    walk = walk_planning_reward(metrics) / 3.0
    assert mixed_planning_reward(metrics) == pytest.approx(0.5 * 0.6 + 0.5 * walk)
    assert mixed_planning_reward(metrics, run_weight=1.0, walk_weight=0.0) == pytest.approx(0.6)
    values = mixed_planning_reward(make_metrics(pdms=np.linspace(0, 1, 5), endpoint_l1=np.linspace(0, 80, 5)))
    assert values.shape == (5,) and np.all((values >= 0) & (values <= 1))
    with pytest.raises(ValueError, match="run_weight"):
        mixed_planning_reward(metrics, run_weight=-1.0)


def test_total_reward_adds_aux_and_weights_planning():
    metrics = make_metrics(pdms=0.5, ep=0.25)
    reward = TotalReward("run", aux=lambda m: 0.1 * m["ep"], lambda_plan=2.0)
    assert reward(metrics) == pytest.approx(0.025 + 2.0 * 0.5)
    assert total_reward(metrics, "walk", lambda_plan=0.5, delta=5.0) == pytest.approx(
        0.5 * walk_planning_reward(metrics, delta=5.0)
    )
    assert TotalReward("walk").gate_terms == ("nc", "dac") and TotalReward("run").gate_terms is None
    assert TotalReward("run").vectorized and not TotalReward("run", aux=lambda m: 0.0).vectorized
    with pytest.raises(ValueError, match="lambda_plan"):
        TotalReward("run", lambda_plan=float("nan"))


@pytest.mark.parametrize(
    ("fn", "needed"),
    [
        (run_planning_reward, "pdms"),
        (walk_planning_reward, "endpoint_l1"),
        (walk_planning_reward, "nc"),
        (functools.partial(walk_planning_reward, safety_terms=("nc", "dac", "ttc")), "ttc"),
        (mixed_planning_reward, "pdms"),
    ],
)
def test_missing_key_names_key_and_contract(fn, needed):
    metrics = make_metrics()
    del metrics[needed]
    with pytest.raises(KeyError, match=rf"'{needed}'.*docs/scoring\.md section 8"):
        fn(metrics)


def test_rewards_read_only_contract_keys():
    data = make_metrics(endpoint_l1=12.0) | {"secret_extra": 1.0, "progress": 3.0}
    for name in ("run", "walk", "mixed", *WALK_PRESETS):
        recorder = RecordingMapping(data)
        get_reward(name)(recorder)
        assert recorder.read and recorder.read <= set(METRIC_KEYS), name


def test_bad_terms():
    with pytest.raises(ValueError, match="safety_terms"):
        walk_planning_reward(make_metrics(), safety_terms=("speed",))
    with pytest.raises(ValueError, match="gate_terms"):
        walk_planning_reward(make_metrics(), gate_terms=())
    # an empty safety sum leaves the gated endpoint reward
    assert walk_planning_reward(make_metrics(endpoint_l1=20.0), safety_terms=()) == pytest.approx(0.8)


def test_registry():
    assert {"run", "walk", "mixed"} <= set(rewards.reward_names())
    with pytest.raises(ValueError, match=r"unknown reward 'nope'; known rewards: .*mixed.*run.*walk"):
        get_reward("nope")
    with pytest.raises(ValueError, match="already registered"):
        register_reward("run", run_planning_reward)
    with pytest.raises(ValueError, match="does not take"):
        get_reward("run", delta=3.0)
    name = "test_rewards_progress_bonus"
    register_reward(name, lambda m: 2.0 * m["ep"], overwrite=True)
    assert get_reward(name)(make_metrics(ep=0.25)) == pytest.approx(0.5)
    assert not get_reward(name).vectorized and get_reward("walk").vectorized
    assert reward_gate_terms(get_reward("walk", gate_terms=("dac",))) == ("dac",)
    assert reward_gate_terms(get_reward(name)) is None
    assert get_reward("walk", delta=5.0)(make_metrics(endpoint_l1=10.0)) == pytest.approx(2.8)
    with pytest.raises(ValueError, match="reward must be"):
        rewards.make_reward(3.0)
