"""Scenes, scores and observations are bit-identical to ``tests/data/scoring_golden.npz``.

The file holds, for 12 seeds of every suite, the scores of 6 fixed plans per scene, a hash of the scenes and the
first ``DrivingVecEnv`` observations, recorded before the re-layout of issue 14 (see
``tests/data/make_scoring_golden.py``). A moved or refactored module must not change a single bit of them.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
RERECORD = "python tests/data/make_scoring_golden.py"


def _recorder():
    spec = importlib.util.spec_from_file_location("make_scoring_golden", DATA / "make_scoring_golden.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


recorder = _recorder()


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    with np.load(recorder.GOLDEN) as f:
        return {key: f[key] for key in f.files}


def _difference(new: np.ndarray, old: np.ndarray) -> str:
    if new.dtype != old.dtype or new.shape != old.shape:
        return f"dtype / shape {new.dtype} {new.shape}, recorded {old.dtype} {old.shape}"
    if np.issubdtype(new.dtype, np.number):
        same = new == old
        if np.issubdtype(new.dtype, np.floating):
            same |= np.isnan(new) & np.isnan(old)
        diff = np.where(same, 0.0, np.abs(new.astype(np.float64) - old.astype(np.float64)))
        return f"{int((~same).sum())} of {new.size} entries differ, largest difference {np.nanmax(diff, initial=0.0):.3g}"
    if new.ndim == 0:
        return f"{new.item()!r}, recorded {old.item()!r}"
    return f"{new!r}, recorded {old!r}"


def test_golden_covers_every_suite(golden):
    assert sorted({key.split("/", 1)[0] for key in golden}) == sorted(recorder.SUITES)


@pytest.mark.parametrize("suite", recorder.SUITES)
def test_bit_identical_to_golden(suite, golden):
    new = recorder.record_suite(suite)
    old = {key.split("/", 1)[1]: value for key, value in golden.items() if key.startswith(f"{suite}/")}
    assert sorted(new) == sorted(old), (
        f"{suite}: keys differ from {recorder.GOLDEN.name}: new {sorted(set(new) - set(old))}, "
        f"missing {sorted(set(old) - set(new))}. After an intended change, re-record with `{RERECORD}`."
    )
    changed = [
        f"  {suite}/{key}: {_difference(new[key], old[key])}"
        for key in sorted(old)
        if new[key].dtype != old[key].dtype or new[key].shape != old[key].shape or new[key].tobytes() != old[key].tobytes()
    ]
    assert not changed, (
        f"{suite}: values differ from tests/data/{recorder.GOLDEN.name} (not bit-identical):\n"
        + "\n".join(changed)
        + f"\nIf the change of scenes, scores or observations is intended, re-record with `{RERECORD}` "
        "and say so in the CHANGELOG; otherwise the change broke behaviour."
    )
