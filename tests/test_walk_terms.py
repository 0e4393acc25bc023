"""Walk's terms made visible (issue 20): endpoint and gate activity per rollout, the dead-R_end warning, the hook."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from sb3_rtw import recipes
from sb3_rtw.stages import Stage
from sb3_rtw.walk_terms import LOG_KEYS, WalkTermMonitor, reward_endpoint_params, walk_term_activity


def _groups(d_e, nc=None, dac=None):
    d = np.asarray(d_e, dtype=np.float64)
    return {
        "endpoint_l1": d,
        "nc": np.ones_like(d) if nc is None else np.asarray(nc, dtype=np.float64),
        "dac": np.ones_like(d) if dac is None else np.asarray(dac, dtype=np.float64),
    }


def test_activity_counts_plans_past_the_first_step_and_groups_that_vary():
    # delta 10: k >= 1 from d_E >= 20 m. Group 0 all below, group 1 mixed (25 m: k = 1), group 2 all at k = 1.
    metrics = _groups([[1.0, 2.0, 3.0, 19.9], [2.0, 25.0, 3.0, 4.0], [21.0, 22.0, 29.0, 25.0]])
    got = walk_term_activity(metrics, delta=10.0)
    assert got["endpoint_active"] == pytest.approx(5 / 12)
    assert got["endpoint_varies"] == pytest.approx(1 / 3)  # group 2: every plan at R_end = 0.8, no spread
    assert got["gate_varies"] == 0.0
    # delta 2.5: the first step is at 5 m; group 0 now varies too, group 2 is at the floor (R_end = 0) throughout
    tight = walk_term_activity(metrics, delta=2.5)
    assert tight["endpoint_active"] == pytest.approx(6 / 12) and tight["endpoint_varies"] == pytest.approx(2 / 3)
    # the gate varies where some plans collide or leave the drivable area and others do not
    gated = _groups(np.ones((3, 2)), nc=[[1.0, 0.0], [0.5, 0.5], [0.0, 0.0]], dac=[[1, 1], [1, 1], [1, 0]])
    assert walk_term_activity(gated)["gate_varies"] == pytest.approx(1 / 3)
    # NaN plans (a sub-env without metrics) are left out; a group with fewer than two plans does not vary
    nan = walk_term_activity(_groups([[np.nan, 30.0], [1.0, 30.0]]))
    assert nan["endpoint_active"] == pytest.approx(2 / 3) and nan["endpoint_varies"] == pytest.approx(0.5)
    with pytest.raises(KeyError, match="endpoint_l1"):
        walk_term_activity({"nc": np.ones((1, 2)), "dac": np.ones((1, 2))})


def test_endpoint_params_of_stage_rewards():
    assert reward_endpoint_params(Stage("w", "walk", epochs=1, reward_kwargs={"delta": 5.0}).reward_fn) == (5.0, 0.2)
    assert reward_endpoint_params(Stage("w", "walk_released", epochs=1).reward_fn) == (10.0, 0.2)
    mixed = Stage("m", "mixed", epochs=1, reward_kwargs={"delta": 2.5, "eta": 0.1}).reward_fn
    assert reward_endpoint_params(mixed) == (2.5, 0.1)
    assert reward_endpoint_params(Stage("r", "run", epochs=1).reward_fn) is None
    assert reward_endpoint_params(lambda metrics: 0.0) is None


class _Logger:
    def __init__(self):
        self.values = {}

    def record(self, key, value, exclude=None):
        self.values[key] = value


def test_monitor_logs_every_rollout_and_warns_once_per_stage_with_a_dead_endpoint():
    stages = recipes.run_then_walk(1, 1, delta=10.0)
    monitor = WalkTermMonitor(stages)
    assert monitor.has_endpoint == [False, True] and monitor.params == [(10.0, 0.2), (10.0, 0.2)]
    logger = _Logger()
    close = _groups([[1.0, 2.0], [3.0, 4.0]], nc=[[1.0, 0.0], [1.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        monitor.on_rollout_end(0, close, logger)  # Run: measured at Walk's delta, never warns
        monitor.on_rollout_end(1, dict(close), logger)  # the first Walk rollout closes Run silently
    assert logger.values[LOG_KEYS["endpoint_active"]] == 0.0 and logger.values[LOG_KEYS["gate_varies"]] == 0.5
    monitor.on_rollout_end(1, dict(close), logger)
    with pytest.warns(UserWarning, match=r"stage 'walk': the Walk endpoint term R_end \(delta=10 m.*2 rollouts"):
        monitor.finish()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        monitor.finish()  # once per stage
    # a stage in which R_end varies in some group does not warn
    live = WalkTermMonitor(recipes.only_walk(1, delta=2.5))
    live.on_rollout_end(0, _groups([[1.0, 30.0]]), None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        live.finish()
    # a schedule without any endpoint term logs nothing
    quiet = WalkTermMonitor(recipes.only_run(1))
    quiet.on_rollout_end(0, close, logger := _Logger())
    assert logger.values == {}


class _Spy(BaseCallback):
    def __init__(self):
        super().__init__()
        self.seen = []

    def _on_step(self):
        return True

    def _on_rollout_end(self):
        self.seen.append({k: v for k, v in self.logger.name_to_value.items() if k.startswith("rollout/walk_")})


def test_schedule_logs_walk_terms_under_rollout():
    import rtw_drive
    from rtw_drive.vec_env import DrivingVecEnv

    from sb3_rtw.grpo import GRPO
    from sb3_rtw.schedule import StageScheduleCallback

    env = DrivingVecEnv(8, scenes=rtw_drive.make_scenes("train", rtw_drive.suite_seeds("train")[:8]))
    model = GRPO("RunWalkPolicy", env, group_size=4, batch_size=4, policy_kwargs={"net_arch": [16]}, seed=0)
    schedule = StageScheduleCallback(recipes.run_then_walk(0.5, 0.5, delta=2.5), min_safe_support=0.0)
    spy = _Spy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(10**5, callback=[schedule, spy])
    assert len(spy.seen) == 2 and all(set(seen) == set(LOG_KEYS.values()) for seen in spy.seen)
    assert all(0.0 <= v <= 1.0 for seen in spy.seen for v in seen.values())
    assert schedule.walk_terms.stats[1]["rollouts"] == 1
