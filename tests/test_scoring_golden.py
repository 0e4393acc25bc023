"""Scenes, scores and observations reproduce ``tests/data/scoring_golden.npz`` on any CPU, within tolerances.

The file holds, for 12 seeds of every suite, the scores of 6 fixed plans per scene, a fingerprint of the scenes and
the first ``DrivingVecEnv`` observations (see ``tests/data/make_scoring_golden.py``). Floating-point results differ
in the last bits between CPUs, BLAS kernels and numpy / torch versions, so the recorded values are compared with
tolerances that fit each quantity:

- discrete sub-scores (NC, DAC, DDC, TLC, TTC, comfort, LK, HC, EC, collision flags, validity): exactly;
- continuous scores (progress, EP, PDMS, EPDMS, L2, endpoint distance) and the plans: ``rtol 1e-9, atol 1e-12``
  (a real change of a rule moves them by far more; the cross-CPU spread measured is below 1e-12 relative);
- the scenes' floats (coordinates, speeds, through their sums and samples): ``rtol 1e-9, atol 1e-9``, their
  structure (ids, kinds, counts) exactly;
- float32 observations: ``rtol 1e-5, atol 1e-5``.

Bit identity is checked separately and only within one process (``test_same_bits_twice_in_one_process``).
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
RERECORD = "python tests/data/make_scoring_golden.py"

#: score keys (after ``score/``) whose values vary continuously; every other score key is compared exactly
CONTINUOUS_SCORES = ("progress", "ep", "ep_epdms", "pdms", "epdms", "epdms_unfiltered", "endpoint_l1")
CONTINUOUS_PREFIXES = ("l2_",)
#: (rtol, atol) by kind of array
TOLERANCES = {
    "continuous": (1e-9, 1e-12),
    "scene_floats": (1e-9, 1e-9),
    "float32": (1e-5, 1e-5),
}
#: bit-exact values that are only compared within one machine
MACHINE_LOCAL = ("scene_sha256",)


def _recorder():
    spec = importlib.util.spec_from_file_location("make_scoring_golden", DATA / "make_scoring_golden.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


recorder = _recorder()


def tolerance(key: str, value: np.ndarray) -> tuple[float, float] | None:
    """The ``(rtol, atol)`` a recorded array is held to, or ``None`` for an exact comparison."""
    if key == "scene_floats":
        return TOLERANCES["scene_floats"]
    if value.dtype == np.float32:
        return TOLERANCES["float32"]
    if key == "plans":
        return TOLERANCES["continuous"]
    if key.startswith("score/"):
        name = key.split("/", 1)[1]
        if name in CONTINUOUS_SCORES or name.startswith(CONTINUOUS_PREFIXES):
            return TOLERANCES["continuous"]
    return None


def difference(key: str, new: np.ndarray, old: np.ndarray) -> str | None:
    """``None`` when ``new`` reproduces the recorded ``old`` within the key's tolerance, else what differs."""
    if new.dtype != old.dtype or new.shape != old.shape:
        return f"dtype / shape {new.dtype} {new.shape}, recorded {old.dtype} {old.shape}"
    if not np.issubdtype(new.dtype, np.number):
        return None if np.array_equal(new, old) else f"{new!r}, recorded {old!r}"
    tol = tolerance(key, old)
    a, b = new.astype(np.float64), old.astype(np.float64)
    both_nan = np.isnan(a) & np.isnan(b)
    if tol is None:
        bad = ~((a == b) | both_nan)
        what = "exact"
    else:
        rtol, atol = tol
        bad = ~(np.isclose(a, b, rtol=rtol, atol=atol) | both_nan)
        what = f"rtol {rtol:g}, atol {atol:g}"
    if not bad.any():
        return None
    diff = np.where(bad, np.abs(a - b), 0.0)
    return f"{int(bad.sum())} of {new.size} entries outside {what}, largest difference {np.nanmax(diff, initial=0.0):.3g}"


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    with np.load(recorder.GOLDEN) as f:
        return {key: f[key] for key in f.files}


def test_golden_covers_every_suite(golden):
    assert sorted({key.split("/", 1)[0] for key in golden}) == sorted(recorder.SUITES)


def test_discrete_and_continuous_keys_are_classified(golden):
    """Every continuous score key is listed (a new one would otherwise be compared exactly and fail on another CPU)."""
    for key, value in golden.items():
        name = key.split("/", 1)[1]
        if name.startswith("score/") and tolerance(name, value) is None:
            distinct = np.unique(value[np.isfinite(value)])
            # flags take 2-3 values; the stp3 collision rates (a share of 6 steps) up to 7
            assert distinct.size <= 7, (
                f"{key} looks continuous ({distinct.size} distinct values): list it in CONTINUOUS_SCORES"
            )


@pytest.mark.parametrize("suite", recorder.SUITES)
def test_reproduces_golden(suite, golden):
    new = recorder.record_suite(suite)
    old = {key.split("/", 1)[1]: value for key, value in golden.items() if key.startswith(f"{suite}/")}
    assert sorted(new) == sorted(old), (
        f"{suite}: keys differ from {recorder.GOLDEN.name}: new {sorted(set(new) - set(old))}, "
        f"missing {sorted(set(old) - set(new))}. After an intended change, re-record with `{RERECORD}`."
    )
    changed = []
    for key in sorted(old):
        if key in MACHINE_LOCAL:
            continue
        problem = difference(key, new[key], old[key])
        if problem is not None:
            changed.append(f"  {suite}/{key}: {problem}")
    assert not changed, (
        f"{suite}: values differ from tests/data/{recorder.GOLDEN.name} beyond their tolerances:\n"
        + "\n".join(changed)
        + f"\nIf the change of scenes, scores or observations is intended, re-record with `{RERECORD}` "
        "and say so in the CHANGELOG; otherwise the change broke behaviour."
    )


def test_same_bits_twice_in_one_process():
    """Machine-local determinism: the same call twice in one process gives identical bits, scene hash included."""
    first, second = recorder.record_suite("navtest"), recorder.record_suite("navtest")
    assert sorted(first) == sorted(second)
    for key in first:
        assert first[key].dtype == second[key].dtype and first[key].shape == second[key].shape, key
        assert first[key].tobytes() == second[key].tobytes(), f"navtest/{key} differs between two identical calls"


def test_tolerances_catch_real_changes(golden):
    """The comparison passes last-bit noise and fails a change of a rule's size or a flipped discrete score."""
    ep, nc = golden["navtest/score/ep"], golden["navtest/score/nc"]
    assert difference("score/ep", ep * (1 + 1e-13), ep) is None
    assert difference("score/ep", ep + 1e-6, ep) is not None
    flipped = nc.copy()
    flipped.flat[0] = 0.5 if flipped.flat[0] != 0.5 else 1.0
    assert difference("score/nc", flipped, nc) is not None
    obs = golden["navtest/vec_obs"]
    assert difference("vec_obs", obs + np.float32(1e-7), obs) is None
    assert difference("vec_obs", obs + np.float32(1e-2), obs) is not None
