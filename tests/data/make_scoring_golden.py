"""Record ``tests/data/scoring_golden.npz``, the values ``tests/test_scoring_golden.py`` holds the code to.

For the first 12 seeds of every suite it stores, under ``"{suite}/..."``:

- ``seeds`` and ``plans``: the seeds and 6 fixed plans per scene, (12, 6, 8, 3): the human plan, constant velocity,
  braking at 3 m/s^2, a 3.5 m lane change to the left over 2 s, the human plan plus seeded noise, standing still;
- ``score/{key}``: every key of ``rtw_drive.score(scenes, plans)``, each (12, 6);
- ``scene_sha256``: a SHA-256 of the scenes' ``to_dict()`` (JSON, sorted keys): bit-exact, so it is only
  compared within one machine (``test_same_bits_twice_in_one_process``), never with the recorded file;
- ``scene_structure_sha256`` and ``scene_floats``: what is compared across machines instead: a SHA-256 of the
  scenes' ``to_dict()`` with every float replaced by a placeholder (ids, kinds, counts, lengths: exact), and per
  scene the count, sum, sum of absolute values and 64 evenly spaced samples of its floats (within a tolerance);
- ``vec_obs``: the first observations of a 4-env ``DrivingVecEnv`` of the suite seeded with 0.

The file was first recorded with the code of commit 9d42008, before the re-layout of issue 14. Re-record it only
after an intended change of the scenes, the scores or the observations (and say so in the CHANGELOG)::

    python tests/data/make_scoring_golden.py
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import rtw_drive
from rtw_drive import testing

GOLDEN = Path(__file__).with_name("scoring_golden.npz")
SUITES = ("train", "navtest", "navhard")
N_SEEDS = 12
PLAN_SEED = 123


def fixed_plans(scene: rtw_drive.Scene, rng: np.random.Generator) -> np.ndarray:
    """The 6 plans (6, 8, 3) scored on ``scene``; ``rng`` draws the noise of the fifth."""
    human = scene.human_plan
    v = float(scene.ego.speed)
    plans = [
        human,
        testing.constant_velocity_plan(v),
        testing.constant_accel_plan(v, -3.0),
        testing.lane_change_plan(max(v, 3.0), 3.5, 2.0),
        human + np.cumsum(rng.normal(0, [0.4, 0.4, 0.03], (8, 3)), axis=0),
        np.zeros((8, 3)),
    ]
    return np.stack(plans)


def scene_fingerprint(scenes: list[rtw_drive.Scene]) -> tuple[str, np.ndarray]:
    """The scenes' structure hash and per-scene float summary (count, sum, sum of |x|, 64 samples), (S, 67)."""
    structures, summaries = [], []
    for scene in scenes:
        floats: list[float] = []

        def strip(value, floats=floats):
            if isinstance(value, np.ndarray):
                value = value.tolist()
            if isinstance(value, dict):
                return {key: strip(item) for key, item in value.items()}
            if isinstance(value, (list, tuple)):
                return [strip(item) for item in value]
            if isinstance(value, (float, np.floating)):
                floats.append(float(value))
                return "<float>"
            if isinstance(value, np.integer):
                return int(value)
            return value

        structures.append(strip(scene.to_dict()))
        x = np.asarray(floats, dtype=np.float64)
        samples = x[np.linspace(0, x.size - 1, 64).round().astype(np.int64)] if x.size else np.zeros(64)
        summaries.append(np.concatenate([[x.size, x.sum(), np.abs(x).sum()], samples]))
    digest = hashlib.sha256(json.dumps(structures, sort_keys=True).encode()).hexdigest()
    return digest, np.stack(summaries)


def record_suite(suite: str) -> dict[str, np.ndarray]:
    """The recorded values of one suite, keyed without the ``"{suite}/"`` prefix."""
    seeds = rtw_drive.suite_seeds(suite)[:N_SEEDS]
    scenes = rtw_drive.make_scenes(suite, seeds)
    rng = np.random.default_rng(PLAN_SEED)
    plans = np.stack([fixed_plans(scene, rng) for scene in scenes])
    scores = rtw_drive.score(scenes, plans)
    dicts = json.dumps([scene.to_dict() for scene in scenes], sort_keys=True, default=float)
    out = {"seeds": np.asarray(seeds), "plans": plans}
    out.update({f"score/{key}": np.asarray(value) for key, value in scores.items()})
    out["scene_sha256"] = np.array(hashlib.sha256(dicts.encode()).hexdigest())
    structure, floats = scene_fingerprint(scenes)
    out["scene_structure_sha256"] = np.array(structure)
    out["scene_floats"] = floats
    env = rtw_drive.DrivingVecEnv(num_envs=4, suite=suite)
    env.seed(0)
    out["vec_obs"] = env.reset()
    return out


def record() -> dict[str, np.ndarray]:
    """The recorded values of every suite, keyed ``"{suite}/{key}"``."""
    return {f"{suite}/{key}": value for suite in SUITES for key, value in record_suite(suite).items()}


def main() -> None:
    values = record()
    # write next to the target and rename, so that a crash never leaves a half-written file
    fd, tmp = tempfile.mkstemp(dir=GOLDEN.parent, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **values)
        os.chmod(tmp, 0o644)
        os.replace(tmp, GOLDEN)
    except BaseException:
        os.unlink(tmp)
        raise
    print(f"wrote {GOLDEN} ({len(values)} arrays)")


if __name__ == "__main__":
    main()
