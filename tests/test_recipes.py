"""Tests of the ready-made stage schedules (sb3_rtw.recipes), end to end on rtw_drive's batched VecEnv."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_rtw import recipes
from sb3_rtw.recipes import RECIPES, get_recipe, only_run, only_walk, run_then_walk, walk_and_run, walk_then_run
from sb3_rtw.rewards import METRIC_KEYS, mixed_planning_reward, walk_planning_reward
from sb3_rtw.stages import Stage


def metrics(**overrides):
    base = {key: 1.0 for key in METRIC_KEYS} | {"endpoint_l1": 0.0}
    return base | overrides


def test_run_then_walk_defaults_are_the_autodrive_p3_setting():
    stages = run_then_walk()
    assert [s.name for s in stages] == ["run", "walk"]
    run, walk = stages
    assert (run.epochs, walk.epochs) == (3, 2)
    assert run.reward == "run" and not run.is_walk
    assert walk.is_walk and walk.reanchor and walk.gate_terms == ("nc", "dac")
    assert walk.reward_fn(metrics(endpoint_l1=25.0)) == pytest.approx(2.8)
    # ReCogDrive's 5 + 1, and an ablation preset one argument away
    recog = run_then_walk(run_epochs=5, walk_epochs=1, walk_reward="walk_released", delta=5.0)
    assert (recog[0].epochs, recog[1].epochs) == (5, 1)
    assert recog[1].gate_terms == ("nc", "dac", "ttc")
    assert recog[1].reward_fn(metrics(ttc=0.0)) == 0.0
    assert recog[1].reward_fn(metrics(endpoint_l1=10.0)) == pytest.approx(2.8)
    tuned = run_then_walk(run_learning_rate=1e-4, walk_learning_rate=5e-5, run_beta=0.0, walk_beta=0.1, lr_schedule="cosine")
    assert (tuned[0].learning_rate, tuned[1].learning_rate, tuned[0].beta, tuned[1].beta) == (1e-4, 5e-5, 0.0, 0.1)
    assert {s.lr_schedule for s in tuned} == {"cosine"}


def test_only_run_and_only_walk():
    (run,) = only_run(4)
    assert run.name == "run" and run.epochs == 4 and run.reward_fn(metrics(pdms=0.3)) == pytest.approx(0.3)
    (walk,) = only_walk(2, delta=5.0)
    assert walk.name == "walk" and walk.epochs == 2 and walk.is_walk
    assert walk.reward_fn(metrics(endpoint_l1=10.0)) == pytest.approx(
        walk_planning_reward(metrics(endpoint_l1=10.0), delta=5.0)
    )


def test_walk_then_run_relaxes_the_endpoint_step():
    stages = walk_then_run(walk_epochs=1, run_epochs=2, deltas=(2.5, 5.0, 10.0))
    assert [s.name for s in stages] == ["walk_1", "walk_2", "walk_3", "run"]
    assert [s.epochs for s in stages] == [1, 1, 1, 2]
    # the same endpoint distance is rewarded more as delta is relaxed
    far = metrics(endpoint_l1=12.0)
    values = [s.reward_fn(far) for s in stages[:3]]
    assert values == sorted(values) and values[0] < values[-1]
    assert [s.reward_kwargs["delta"] for s in stages[:3]] == [2.5, 5.0, 10.0]
    # one Walk phase (no re-anchoring between its sub-stages), Run anchored to the end of Walk
    assert [s.reanchor for s in stages] == [False, False, False, True]
    assert walk_then_run(walk_epochs=[1, 2], deltas=(4.0, 8.0))[1].epochs == 2
    with pytest.raises(ValueError, match="deltas must not decrease"):
        walk_then_run(deltas=(10.0, 5.0))
    with pytest.raises(ValueError, match="one per delta"):
        walk_then_run(walk_epochs=[1, 2], deltas=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="delta"):
        walk_then_run(deltas=(0.0, 5.0))


def test_walk_and_run_is_one_mixed_stage():
    (stage,) = walk_and_run(epochs=5, run_weight=0.3, walk_weight=0.7)
    assert stage.name == "walk_and_run" and stage.epochs == 5 and stage.reward == "mixed"
    m = metrics(pdms=0.5, endpoint_l1=30.0)
    assert stage.reward_fn(m) == pytest.approx(mixed_planning_reward(m, run_weight=0.3, walk_weight=0.7))
    assert stage.gate_terms == ("nc", "dac")


def test_registry_of_recipes():
    assert set(RECIPES) == {
        "run_then_walk",
        "only_run",
        "only_walk",
        "walk_then_run",
        "walk_and_run",
        "walk_and_run_alternating",
    }
    for name in RECIPES:
        stages = get_recipe(name)
        assert stages and all(isinstance(s, Stage) for s in stages)
        assert RECIPES[name].__doc__  # each is documented with what it stands for
    assert [s.epochs for s in get_recipe("run_then_walk", run_epochs=5, walk_epochs=1)] == [5, 1]
    with pytest.raises(ValueError, match=r"unknown recipe 'sprint'; known recipes: run_then_walk, only_run"):
        get_recipe("sprint")
    with pytest.raises(ValueError, match="does not take"):
        get_recipe("only_run", walk_epochs=3)
    with pytest.raises(ValueError, match=r"needs a length"):
        only_run(epochs=None)
    assert recipes.__doc__ and "AutoDrive-P3" in recipes.__doc__ and "ReCogDrive" in recipes.__doc__


def test_run_then_walk_on_rtw_drive_end_to_end():
    import rtw_drive
    from rtw_drive.vec_env import DrivingVecEnv

    from sb3_rtw.grpo import GRPO
    from sb3_rtw.schedule import StageScheduleCallback
    from sb3_rtw.wrappers import VecStageRewardWrapper

    scenes = rtw_drive.make_scenes("train", rtw_drive.suite_seeds("train")[:8])
    env = DrivingVecEnv(8, scenes=scenes)
    model = GRPO("RunWalkPolicy", env, group_size=4, batch_size=4, policy_kwargs={"net_arch": [32]}, seed=0)
    # an untrained policy rarely passes the Walk gate: the low-support warning is tested in test_schedule.py
    callback = StageScheduleCallback(run_then_walk(run_epochs=0.5, walk_epochs=0.5), min_safe_support=0.0)
    model.learn(10**6, callback=callback)
    # 8 query seeds, 4 queries per update of 16 samples: half an epoch is one update
    assert callback.transitions == [("run", 0), ("walk", 16)]
    assert callback.finished and isinstance(model.env, VecStageRewardWrapper) and model.env.stage == "walk"
    assert set(rtw_drive.METRIC_KEYS) <= set(model.last_group_metrics)
    np.testing.assert_allclose(model.last_group_rewards, walk_planning_reward(model.last_group_metrics), atol=1e-5)
    assert callback.safe_support is not None and 0.0 <= callback.safe_support <= 1.0
