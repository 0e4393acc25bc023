"""Record ``tests/data/scoring_golden.npz``, the values ``tests/test_scoring_golden.py`` holds the code to, bit for bit.

For the first 12 seeds of every suite it stores, under ``"{suite}/..."``:

- ``seeds`` and ``plans``: the seeds and 6 fixed plans per scene, (12, 6, 8, 3): the human plan, constant velocity,
  braking at 3 m/s^2, a 3.5 m lane change to the left over 2 s, the human plan plus seeded noise, standing still;
- ``score/{key}``: every key of ``rtw_drive.score(scenes, plans)``, each (12, 6);
- ``scene_sha256``: a SHA-256 of the scenes' ``to_dict()`` (JSON, sorted keys);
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
