"""The compiled kernels (``rtw_drive.scoring.kernels``) against the numpy code they replace."""

import numpy as np
import pytest
from rtw_drive import scoring
from rtw_drive.scenes.generator import make_scenes, suite_seeds
from rtw_drive.scoring import kernels
from rtw_drive.scoring.metrics import comfort

pytestmark = pytest.mark.skipif(kernels.numba is None, reason="numba is not installed")


def _both(fn, *args):
    out = {}
    for name in kernels.BACKENDS:
        previous = kernels.set_backend(name)
        try:
            out[name] = fn(*args)
        finally:
            kernels.set_backend(previous)
    return out["numba"], out["numpy"]


def _signals(n: int, t: int, seed: int):
    """Smooth-ish random signals whose filtered values straddle every comfort bound."""
    rng = np.random.default_rng(seed)
    scale = rng.uniform(0.1, 3.0, (n, 1))
    lon = np.cumsum(rng.normal(0.0, 0.3, (n, t)), axis=1) * scale
    heading = np.cumsum(rng.normal(0.0, 0.02, (n, t)) * scale, axis=1) + rng.uniform(-np.pi, np.pi, (n, 1))
    yaw_rate = np.gradient(heading, 0.1, axis=1)
    yaw_accel = np.gradient(yaw_rate, 0.1, axis=1)
    return lon, heading, yaw_rate, yaw_accel


def test_comfort_kernel_matches_numpy():
    args = _signals(600, 41, 0)
    (c1_k, c2_k), (c1_n, c2_n) = _both(comfort.comfort_both, *args)
    np.testing.assert_array_equal(c1_k, c1_n)
    np.testing.assert_array_equal(c2_k, c2_n)
    assert 0.1 < c1_n.mean() < 0.9 and 0.1 < c2_n.mean() < 0.9  # both outcomes are exercised


def test_history_comfort_kernel_matches_numpy():
    lon, heading, yaw_rate, yaw_accel = _signals(600, 55, 1)
    args = (lon[:, :14], heading[:, :14], lon[:, 14:], heading[:, 14:], yaw_rate[:, 14:], yaw_accel[:, 14:])
    hc_k, hc_n = _both(comfort.history_comfort, *args)
    np.testing.assert_array_equal(hc_k, hc_n)
    assert 0.1 < hc_n.mean() < 0.9


def test_whole_scorer_agrees_across_backends():
    scenes = make_scenes("navtest", suite_seeds("navtest")[:24])
    rng = np.random.default_rng(2)
    human = np.stack([np.asarray(s.human_plan, dtype=np.float64) for s in scenes])
    plans = human[:, None] * rng.uniform(0.4, 1.6, (len(scenes), 6, 1, 1))
    plans[..., 1] += rng.normal(0.0, 1.5, (len(scenes), 6, 1)) * (np.arange(1, 9) / 8.0) ** 2
    fast, ref = _both(scoring.score, scenes, plans)
    assert set(fast) == set(ref)
    for key in ref:
        np.testing.assert_allclose(fast[key], ref[key], rtol=1e-9, atol=1e-9, err_msg=key)


def test_raster_codes_kernel_matches_numpy():
    """The compiled raster lookup gives the numpy lookup's codes, inside, on the edges of and outside the rasters."""
    scenes = make_scenes("navtest", suite_seeds("navtest")[:5])
    bank = scoring.batch.Batch([scoring.get_cache(s) for s in scenes]).masks
    rng = np.random.default_rng(3)
    rows = np.repeat(np.arange(5), 40)
    x = bank.x0[rows, None] + rng.uniform(-0.2, 1.2, (200, 30)) * bank.cell[rows, None] * bank.nx[rows, None]
    y = bank.y0[rows, None] + rng.uniform(-0.2, 1.2, (200, 30)) * bank.cell[rows, None] * bank.ny[rows, None]
    x[:, 0] = bank.x0[rows]  # exactly on the raster's edge
    fast, ref = _both(bank.codes, rows[:, None], x, y)
    np.testing.assert_array_equal(fast, ref)
    assert fast.dtype == ref.dtype
    assert (ref == bank.outside_code).any() and (ref != bank.outside_code).any()
