"""One scorer call per GRPO rollout: the experiments' default ``n_envs`` and why it changes nothing but speed."""

from __future__ import annotations

import numpy as np
import pytest
import rtw_drive
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_rtw import GRPO
from sb3_rtw.experiments.common import rollout_envs, train_subset_env
from sb3_rtw.experiments.demo import DemoConfig
from sb3_rtw.experiments.recipe_table.config import RecipesConfig
from sb3_rtw.experiments.training import _rollout_shape

SEEDS = np.asarray(rtw_drive.suite_seeds("train"))[:8]


class _CountSteps(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.steps = 0

    def _on_step(self) -> bool:
        self.steps += 1
        return True


def _train(n_envs: int, updates: int = 2) -> tuple[np.ndarray, np.ndarray, int]:
    th.manual_seed(0)
    model = GRPO(
        "RunWalkPolicy", train_subset_env(n_envs, SEEDS), group_size=4, batch_size=8, n_epochs=1, seed=0, device="cpu",
        policy_kwargs=dict(net_arch=[32, 32], action_scale="box"),
    )  # fmt: skip
    counter = _CountSteps()
    model.learn(updates * 8 * 4, callback=counter)
    weights = th.cat([p.detach().flatten() for p in model.policy.parameters()]).numpy()
    return weights, model.last_group_rewards.copy(), counter.steps


def test_one_wave_per_rollout_trains_the_same_gaussian_policy():
    """32 sub-envs (one wave per rollout of 8 queries x 4) against 16 (two waves): the same plans are sampled, scored
    and trained on, so the weights agree; the rollout takes one vec-env step (one scorer call) instead of two."""
    w_one, r_one, steps_one = _train(rollout_envs(None, 8, 4))
    w_two, r_two, steps_two = _train(16)
    assert (steps_one, steps_two) == (2, 4)
    np.testing.assert_allclose(r_one, r_two, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(w_one, w_two, rtol=1e-6, atol=1e-7)


def test_rollout_envs_defaults():
    assert rollout_envs(None, 128, 8) == 1024
    assert rollout_envs(64, 128, 8) == 64
    assert DemoConfig().n_envs is None and RecipesConfig().n_envs is None
    assert rollout_envs(DemoConfig().n_envs, DemoConfig().batch_size, DemoConfig().group_size) == 1024
    quick = RecipesConfig.quick()
    assert rollout_envs(quick.n_envs, quick.batch_size, quick.group_size) == quick.batch_size * quick.group_size
    # sb3-rtw train without env.n_envs: GRPO's own defaults (32 queries x 8) unless the config's grpo section says
    assert _rollout_shape({}) == (32, 8)
    assert _rollout_shape({"batch_size": 4, "group_size": 2}) == (4, 2)


@pytest.mark.parametrize("config", [DemoConfig, RecipesConfig])
def test_n_envs_must_be_positive(config):
    with pytest.raises(ValueError, match="n_envs"):
        config(n_envs=0)
    with pytest.raises(TypeError):  # only n_envs may be None
        config(batch_size=None)


def test_end_episodes_stores_the_numeric_metrics_of_a_wave_at_once():
    from sb3_rtw.grpo import _RolloutGroups

    groups = _RolloutGroups(group_size=2)
    groups.add_queries(2)
    rows = [
        {"pdms": np.float32(0.5), "nc": 1, "safe": True, "scene_id": "abc"},
        {"pdms": 0.25, "nc": None, "safe": False, "scene_id": "def"},
        None,  # an episode whose info has no metrics
        {"pdms": 1.0, "extra": 2.0, "safe": np.bool_(True), "scene_id": "ghi"},
    ]
    rows[3]["unset"] = None  # a key whose only value is None is not a metric
    groups.end_episodes(np.array([0, 1, 2, 3]), rows)
    metrics = groups.metrics()
    assert sorted(metrics) == ["extra", "nc", "pdms", "safe"]  # the string key is not a metric
    np.testing.assert_array_equal(metrics["pdms"], [[0.5, 0.25], [np.nan, 1.0]])
    np.testing.assert_array_equal(metrics["nc"], [[1.0, np.nan], [np.nan, np.nan]])
    np.testing.assert_array_equal(metrics["safe"], [[1.0, 0.0], [np.nan, 1.0]])
    np.testing.assert_array_equal(metrics["extra"], [[np.nan, np.nan], [np.nan, 2.0]])


@pytest.mark.parametrize(
    "rows",
    [
        [{"pdms": 0.5, "nc": 1.0}, {"nc": 0.0, "pdms": np.float32(0.25)}, {"pdms": 1.0, "nc": 1.0}],  # keys in any order
        [{"pdms": 0.5}, {"pdms": 1}, {"pdms": True}],  # one key, ints and bools
        [{"pdms": 0.5, "nc": 1.0}, {"pdms": 0.25}, {"pdms": 1.0, "nc": 0.0}],  # a row lacks a key
        [{"pdms": 0.5, "nc": 1.0}, {"pdms": 0.25, "ec": 1.0}, {"pdms": 1.0, "nc": 0.0}],  # the same number of other keys
        [{"pdms": 0.5, "v": np.zeros(2)}, {"pdms": 0.25, "v": np.ones(2)}, {"pdms": 1.0, "v": np.ones(2)}],  # an array entry
        [{"pdms": 0.5, "id": "a"}, {"pdms": 0.25, "id": "b"}, {"pdms": np.nan, "id": "c"}],  # a string entry, a NaN
    ],
)
def test_end_episodes_stores_what_one_row_at_a_time_would(rows):
    """end_episodes converts a wave's rows in one table where they share their keys and hold numbers; the metrics
    are those of the general path (key by key), here one episode at a time."""
    from sb3_rtw.grpo import _RolloutGroups

    together, one_by_one = _RolloutGroups(group_size=2), _RolloutGroups(group_size=2)
    one_by_one._store_table = lambda index, rows: False  # the general path only
    together.add_queries(2)
    one_by_one.add_queries(2)
    together.end_episodes(np.array([3, 0, 1]), rows)
    for episode, row in zip([3, 0, 1], rows, strict=True):
        one_by_one.end_episodes(np.array([episode]), [row])
    expected = one_by_one.metrics()
    assert list(together.metrics()) == list(dict.fromkeys(k for row in rows for k in row if k in expected))
    for key, value in together.metrics().items():
        np.testing.assert_array_equal(value, expected[key])
