"""Models saved before the re-layout of sb3_rtw (tests/data/legacy_models) still load, predict the same and train on.

The zips were saved by ``tests/data/legacy_models/record.py`` with the code of commit 9d42008, one per planner head,
after a StageScheduleCallback run with a cosine stage learning-rate schedule: their ``lr_schedule`` pickles
``sb3_rtw.schedule.StageLRSchedule`` (now defined in :mod:`sb3_rtw.stages` and re-exported by the old path).
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest
import rtw_drive
import torch as th

from sb3_rtw import GRPO

DATA = os.path.join(os.path.dirname(__file__), "data", "legacy_models")
POLICIES = ("RunWalkPolicy", "TokenPolicy", "DiffusionPolicy")


def _load(path: str, **kwargs) -> GRPO:
    """``GRPO.load`` that fails on the warning SB3 gives for an object it cannot unpickle (e.g. a moved class)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = GRPO.load(path, device="cpu", **kwargs)
    unpickled = [str(w.message) for w in caught if "deserialize" in str(w.message)]
    assert not unpickled, unpickled
    return model


@pytest.fixture(scope="module")
def predictions() -> dict[str, np.ndarray]:
    with np.load(os.path.join(DATA, "legacy_predictions.npz")) as data:
        return dict(data)


@pytest.mark.parametrize("policy", POLICIES)
def test_legacy_model_predicts_as_saved(policy, predictions):
    model = _load(os.path.join(DATA, f"legacy_{policy}.zip"))
    assert model.schedule_state["stage_names"] == ["run", "walk"] and model.schedule_state["done"]
    action, _ = model.predict(predictions[f"{policy}/obs"], deterministic=True)
    # float32 network outputs: the last bits differ between CPUs and torch kernels (up to 3.8e-6 seen on plans of
    # tens of metres), so the recorded actions hold within rtol / atol 1e-5, not bit for bit
    np.testing.assert_allclose(action, predictions[f"{policy}/action"], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("policy", POLICIES)
def test_legacy_model_learns_on(policy, predictions, tmp_path):
    env = rtw_drive.DrivingVecEnv(num_envs=4, scenes=rtw_drive.make_scenes("train", range(8)))
    model = _load(os.path.join(DATA, f"legacy_{policy}.zip"), env=env)
    start, updates = model.num_timesteps, model._n_updates
    model.learn(2 * model.group_size * model.batch_size, reset_num_timesteps=False)  # two updates
    assert model.num_timesteps == start + 2 * model.group_size * model.batch_size
    assert model._n_updates == updates + 2
    assert all(th.isfinite(v).all() for v in model.policy.state_dict().values() if v.is_floating_point())
    # a model saved by the current code loads back and predicts the same
    path = str(tmp_path / "resaved.zip")
    model.save(path)
    obs = predictions[f"{policy}/obs"]
    np.testing.assert_array_equal(_load(path).predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    env.close()
