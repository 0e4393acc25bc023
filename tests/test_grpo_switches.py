"""GRPO's TRL / verl switches (issue 21): dynamic sampling, GSPO ratios, the dapo loss, several rewards (GDPO),
reference sync, their logs; and the recipes on a user env (issue 23, items 6 and 8)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from planner_checks import PlanBandit
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_rtw import recipes
from sb3_rtw.buffers import group_advantages, multi_objective_advantages
from sb3_rtw.grpo import GRPO, importance_log_ratio
from sb3_rtw.grpo_params import FOREIGN_NAMES
from sb3_rtw.rewards import MultiReward, make_reward
from sb3_rtw.schedule import Plateau, Stage, StageScheduleCallback


class Collect(KVWriter):
    """Logger output that keeps every dumped row with its step."""

    def __init__(self):
        self.rows: list[tuple[int, dict]] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.rows.append((step, dict(key_values)))

    def values(self, key: str) -> list:
        return [row[key] for _, row in self.rows if key in row]


def collecting_logger(model: GRPO) -> Collect:
    out = Collect()
    model.set_logger(Logger(None, [out]))
    return out


class HalfFlatEnv(gym.Env):
    """One-step env with finite query seeds: even seeds pay a constant reward (zero spread), odd seeds pay
    -(a - target)^2; the observation says the seed's parity, so the buffer shows which groups were kept."""

    query_seeds = tuple(range(100, 116))

    def __init__(self, all_flat: bool = False):
        self.observation_space = spaces.Box(-1, 1, (2,), np.float32)
        self.action_space = spaces.Box(-2, 2, (1,), np.float32)
        self.all_flat = all_flat

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.flat = self.all_flat or (seed is not None and seed % 2 == 0)
        self.target = self.np_random.uniform(-1, 1)
        return np.array([self.target, 1.0 if self.flat else -1.0], np.float32), {}

    def step(self, action):
        err = float((action[0] - self.target) ** 2)
        reward = 1.0 if self.flat else -err
        return np.zeros(2, np.float32), reward, True, False, {"metrics": {"err": err}}


def _model(env, **kwargs) -> GRPO:
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("device", "cpu")
    return GRPO("RunWalkPolicy", env, **kwargs)


def _params(policy: th.nn.Module) -> list[th.Tensor]:
    return [p.detach().clone() for p in policy.parameters()]


# ------------------------------------------------------------------------------------ dynamic sampling
def test_without_dynamic_sampling_zero_spread_groups_are_trained_on() -> None:
    model = _model(make_vec_env(HalfFlatEnv, n_envs=4, seed=0), group_size=4, batch_size=8)
    model.learn(32)
    assert (model.rollout_buffer.observations[:, 1] > 0).any()  # today's GRPO keeps the flat groups


def test_filter_never_trains_on_a_zero_spread_group() -> None:
    model = _model(make_vec_env(HalfFlatEnv, n_envs=4, seed=0), group_size=4, batch_size=8, dynamic_sampling="filter")
    out = collecting_logger(model)
    model.learn(64)
    buffer = model.rollout_buffer
    assert buffer.size > 0 and (buffer.observations[:, 1] < 0).all()  # only the informative (odd-seed) groups
    assert (buffer.advantages != 0).all()
    dropped = out.values("rollout/frac_groups_dropped")
    assert len(dropped) == 2 and all(0 < d < 1 for d in dropped)
    assert out.values("train/effective_samples")[-1] == buffer.size
    # every kept episode's advantage is its group's: mean zero per group
    adv = buffer.advantages.numpy()
    groups = buffer.group_ids.numpy()
    for g in np.unique(groups):
        assert abs(adv[groups == g].mean()) < 1e-5


def test_resample_fills_the_batch_with_informative_groups() -> None:
    model = _model(make_vec_env(HalfFlatEnv, n_envs=4, seed=0), group_size=4, batch_size=6, dynamic_sampling="resample")
    out = collecting_logger(model)
    model.learn(24)
    assert model.rollout_buffer.size == 6 * 4  # batch_size informative groups
    assert (model.rollout_buffer.observations[:, 1] < 0).all()
    assert out.values("rollout/resample_rollouts")[-1] >= 1
    assert out.values("rollout/frac_groups_resampled")[-1] > 0
    assert model.num_timesteps > 24  # the resampled episodes cost env steps and are counted


class OneFlatEnv(HalfFlatEnv):
    """Only the seed 100 pays a constant reward."""

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        self.flat = seed == 100
        obs[1] = 1.0 if self.flat else -1.0
        return obs, info


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_resample_collects_only_the_missing_groups(seed) -> None:
    model = _model(
        make_vec_env(OneFlatEnv, n_envs=4, seed=0), group_size=4, batch_size=8, dynamic_sampling="resample", seed=seed
    )
    out = collecting_logger(model)
    model.learn(32)
    assert model.rollout_buffer.size == 8 * 4 and (model.rollout_buffer.observations[:, 1] < 0).all()
    # one group of 8 missing at an informative share of 7/8: ceil(1 / (7/8)) = 2 more queries, not a whole batch
    expected = {0: 32, 1: 40}[out.values("rollout/resample_rollouts")[-1]]
    assert model.num_timesteps == expected


def test_resample_is_bounded_and_an_all_flat_rollout_updates_nothing() -> None:
    env = make_vec_env(HalfFlatEnv, n_envs=4, seed=0, env_kwargs={"all_flat": True})
    model = _model(env, group_size=4, batch_size=2, dynamic_sampling="resample", max_resample_rollouts=3, beta=0.0)
    out = collecting_logger(model)
    before = _params(model.policy)
    model.learn(8)
    assert out.values("rollout/resample_rollouts") == [3]
    assert out.values("rollout/frac_groups_dropped") == [1.0]
    assert model.num_timesteps == 4 * 2 * 4
    assert model.rollout_buffer.size == 0 and model._n_updates == 0
    assert all(th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))


def test_dynamic_sampling_std_threshold_for_continuous_rewards() -> None:
    model = _model(
        make_vec_env(HalfFlatEnv, n_envs=4, seed=0),
        group_size=4,
        batch_size=8,
        dynamic_sampling="filter",
        dynamic_sampling_std=1e6,
    )
    model.learn(32)
    assert model.rollout_buffer.size == 0  # no group's spread exceeds the threshold


# ------------------------------------------------------------------------------ GSPO sequence ratios
def test_sequence_ratio_equals_token_ratio_for_one_token_samples() -> None:
    log_prob, old = th.randn(16, 1), th.randn(16, 1)
    assert th.allclose(importance_log_ratio(log_prob, old, "sequence"), importance_log_ratio(log_prob, old, "token"))


def test_sequence_ratio_is_the_geometric_mean_and_differs_when_tokens_disagree() -> None:
    old = th.zeros(2, 2)
    log_prob = th.log(th.tensor([[2.0, 0.5], [1.5, 1.5]]))
    token = th.exp(importance_log_ratio(log_prob, old, "token"))
    sequence = th.exp(importance_log_ratio(log_prob, old, "sequence"))
    assert sequence.shape == (2, 1)
    assert th.allclose(sequence[:, 0], th.tensor([1.0, 1.5]))  # sqrt(2 * 0.5), sqrt(1.5 * 1.5)
    assert not th.allclose(token, sequence.expand(-1, 2))
    # clipped per sample: the first sample's tokens would be clipped one by one, its sequence ratio is not
    clip = 0.2
    assert ((token[0] < 1 - clip) | (token[0] > 1 + clip)).all()
    assert (sequence[0] - 1).abs().item() < 1e-6


def _token_model(level: str) -> GRPO:
    env = make_vec_env(PlanBandit, n_envs=4, seed=0)
    policy_kwargs = dict(net_arch=[32], hidden_size=32, n_bins=16)
    return GRPO(
        "TokenPolicy",
        env,
        group_size=4,
        batch_size=2,
        n_epochs=3,
        learning_rate=3e-3,
        beta=0.0,
        importance_sampling_level=level,
        policy_kwargs=policy_kwargs,
        seed=0,
        device="cpu",
    )


def test_gspo_on_the_token_head_trains_differently_from_token_ratios() -> None:
    results = {}
    for level in ("token", "sequence"):
        model = _token_model(level)
        assert model.policy.n_tokens > 1
        out = collecting_logger(model)
        model.learn(8)
        results[level] = (out.values("train/clip_fraction")[-1], _params(model.policy))
    assert results["token"][0] != results["sequence"][0]
    assert any(not th.allclose(a, b) for a, b in zip(results["token"][1], results["sequence"][1], strict=True))


def test_gspo_with_one_token_heads_is_the_token_update() -> None:
    params = {}
    for level in ("token", "sequence"):
        model = _model(make_vec_env(HalfFlatEnv, n_envs=4, seed=0), group_size=4, batch_size=4, n_epochs=3)
        model.importance_sampling_level = level
        model.learn(16)
        params[level] = _params(model.policy)
    assert all(th.allclose(a, b, atol=1e-6) for a, b in zip(params["token"], params["sequence"], strict=True))


# -------------------------------------------------------------------------------------------- dapo loss
def test_dapo_divides_by_the_tokens_of_the_whole_batch() -> None:
    model = _model(make_vec_env(HalfFlatEnv, n_envs=2, seed=0), group_size=2, batch_size=1, loss_type="dapo")
    per_token = th.arange(12, dtype=th.float32).reshape(4, 3)
    assert model._aggregate(per_token, 4, 3, batch_tokens=36).item() == pytest.approx(66 / 36)
    assert model._aggregate(per_token, 4, 3).item() == pytest.approx(66 / 12)  # one minibatch: bnpo's mean
    model.loss_type = "bnpo"
    assert model._aggregate(per_token, 4, 3, batch_tokens=36).item() == pytest.approx(66 / 12)


def test_dapo_trains_with_minibatches() -> None:
    model = _model(make_vec_env(HalfFlatEnv, n_envs=4, seed=0), group_size=4, batch_size=4, minibatch_size=4, loss_type="dapo")
    before = _params(model.policy)
    model.learn(16)
    assert model._n_updates == 4
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))


# ------------------------------------------------------------------------------- several rewards (GDPO)
def test_multi_objective_advantages_follow_gdpo() -> None:
    speed = np.array([[0.0, 1.0, 1.0, 0.0], [0.2, 0.2, 0.2, 0.2]])
    safe = np.array([[0.0, 0.0, 10.0, 10.0], [0.0, 5.0, 0.0, 5.0]])
    weights = {"speed": 2.0, "safe": 0.5}
    got = multi_objective_advantages({"speed": speed, "safe": safe}, weights, "group", 1e-4)
    a_speed, _ = group_advantages(speed, "group", 1e-4)
    a_safe, _ = group_advantages(safe, "group", 1e-4)
    combined = 2.0 * a_speed + 0.5 * a_safe
    expected = (combined - combined.mean()) / (combined.std(ddof=1) + 1e-4)
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    # summing first lets the large-scale reward decide: the orders differ
    summed, _ = group_advantages(2.0 * speed + 0.5 * safe, "group", 1e-4)
    assert not np.allclose(np.argsort(summed[0]), np.argsort(got[0]))


class SpeedSafetyEnv(gym.Env):
    """One-step env reporting two rewards' inputs in info["metrics"]: speed (the action) and safe (speed <= 1)."""

    def __init__(self):
        self.observation_space = spaces.Box(-1, 1, (1,), np.float32)
        self.action_space = spaces.Box(0, 2, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        speed = float(action[0])
        metrics = {"speed": speed, "safe": float(speed <= 1.0)}
        return np.zeros(1, np.float32), 0.0, True, False, {"metrics": metrics}


def test_several_rewards_are_reported_logged_and_normalised_one_by_one() -> None:
    env = DummyVecEnv([SpeedSafetyEnv for _ in range(4)])
    model = _model(env, group_size=4, batch_size=4, beta=0.0)
    out = collecting_logger(model)
    stage = Stage(
        "both",
        {"speed": "key:speed", "safe": "key:safe"},
        reward_weights={"speed": 1.0, "safe": 3.0},
        multi_objective_aggregation="normalize_then_sum",
        timesteps=16,
    )
    model.learn(16, callback=StageScheduleCallback([stage]))
    components = model.last_group_components
    assert set(components) == {"speed", "safe"}
    np.testing.assert_allclose(model.last_group_rewards, components["speed"] + 3.0 * components["safe"], rtol=1e-5)
    assert model.multi_objective_aggregation == "normalize_then_sum"  # the stage's (the last stage's stays, as beta)
    assert model.reward_weights == {"speed": 1.0, "safe": 3.0}
    assert out.values("rollout/reward/speed_mean")[-1] == pytest.approx(components["speed"].mean())
    assert out.values("rollout/reward/safe_std")[-1] == pytest.approx(components["safe"].std(ddof=1))
    # the advantages are GDPO's, not those of the summed return
    adv, _ = model._advantages(model.last_group_rewards, components)
    np.testing.assert_allclose(adv, multi_objective_advantages(components, model.reward_weights), rtol=1e-6)
    summed, _ = group_advantages(model.last_group_rewards)
    assert not np.allclose(adv, summed, atol=1e-3)


def test_multi_reward_names_and_weights() -> None:
    def speed(metrics):
        return metrics["speed"]

    reward = make_reward([speed, "key:safe"])
    assert isinstance(reward, MultiReward) and list(reward.rewards) == ["speed", "safe"]
    assert reward({"speed": 2.0, "safe": 1.0}) == pytest.approx(3.0)
    assert MultiReward([speed, "key:safe"], [0.5, 2.0])({"speed": 2.0, "safe": 1.0}) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="one weight per reward"):
        MultiReward([speed, "key:safe"], [1.0])
    with pytest.raises(ValueError, match="unique"):
        MultiReward(["key:safe", "key:safe"])
    with pytest.raises(ValueError, match="reward_weights need several rewards"):
        Stage("s", "run", timesteps=8, reward_weights=[1.0])


# -------------------------------------------------------------------------------------- reference sync
def test_sync_ref_model_mixes_the_reference_every_n_steps() -> None:
    model = _model(
        make_vec_env(HalfFlatEnv, n_envs=4, seed=0),
        group_size=4,
        batch_size=4,
        beta=0.1,
        sync_ref_model=True,
        ref_model_sync_steps=2,
        ref_model_mixup_alpha=0.25,
    )
    ref0 = {k: v.clone() for k, v in model.ref_policy.state_dict().items()}
    model.learn(16)  # one optimizer step: no sync yet
    assert all(th.equal(ref0[k], v) for k, v in model.ref_policy.state_dict().items())
    model.learn(16, reset_num_timesteps=False)  # second step: ref <- 0.25 policy + 0.75 ref
    policy = model.policy.state_dict()
    for key, value in model.ref_policy.state_dict().items():
        if value.is_floating_point():
            assert th.allclose(value, 0.25 * policy[key] + 0.75 * ref0[key], atol=1e-6)


def test_stage_sync_ref_model_applies_during_its_stage_only() -> None:
    seen = []

    class Spy(StageScheduleCallback):
        def _on_rollout_end(self) -> None:
            seen.append((self.current_stage.name, self.model.sync_ref_model, self.model.dynamic_sampling))
            super()._on_rollout_end()

    model = _model(make_vec_env(HalfFlatEnv, n_envs=4, seed=0), group_size=4, batch_size=2, ref_model_sync_steps=1)
    stages = [
        Stage("a", "key:err", timesteps=8),
        Stage("b", "key:err", timesteps=8, sync_ref_model=True, ref_model_mixup_alpha=1.0, dynamic_sampling="filter"),
        Stage("c", "key:err", timesteps=8),
    ]
    model.learn(24, callback=Spy(stages))
    assert seen == [("a", False, None), ("b", True, "filter"), ("c", False, None)]


# ---------------------------------------------------------------------------------------------- checks
@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(dynamic_sampling="drop"), r"dynamic_sampling must be one of \(None, 'filter', 'resample'\)"),
        (dict(dynamic_sampling_std=-1.0), "dynamic_sampling_std must be a float >= 0"),
        (dict(max_resample_rollouts=-1), "max_resample_rollouts must be an integer >= 0"),
        (dict(importance_sampling_level="seq"), r"importance_sampling_level must be one of \('token', 'sequence'\)"),
        (dict(multi_objective_aggregation="sum"), "multi_objective_aggregation must be one of"),
        (dict(reward_weights=[1.0, 2.0]), "reward_weights must be None or a non-empty mapping"),
        (dict(sync_ref_model="yes"), "sync_ref_model must be True or False"),
        (dict(ref_model_sync_steps=0), "ref_model_sync_steps must be an integer >= 1"),
        (dict(ref_model_mixup_alpha=1.5), r"ref_model_mixup_alpha must be a float in \[0, 1\]"),
    ],
)
def test_bad_switch_values_name_the_parameter(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        _model(make_vec_env(HalfFlatEnv, n_envs=2, seed=0), **kwargs)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(dynamic_sampling="drop"), "Stage 's' dynamic_sampling must be one of"),
        (dict(importance_sampling_level="seq"), "Stage 's' importance_sampling_level must be one of"),
        (dict(ref_model_mixup_alpha=-0.1), "Stage 's' ref_model_mixup_alpha"),
        (dict(multi_objective_aggregation="x"), "Stage 's' multi_objective_aggregation"),
    ],
)
def test_bad_stage_switch_values_name_the_stage_and_parameter(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        Stage("s", "run", timesteps=8, **kwargs)


@pytest.mark.parametrize("name,hint", [("filter_groups", "dynamic_sampling"), ("loss_agg_mode", "'token-mean' is 'dapo'")])
def test_verl_names_say_what_grpo_calls_them(name, hint) -> None:
    assert name in FOREIGN_NAMES
    with pytest.raises(TypeError, match=hint):
        _model(make_vec_env(HalfFlatEnv, n_envs=2, seed=0), **{name: True})


def test_switches_survive_save_and_load(tmp_path) -> None:
    model = _model(
        make_vec_env(HalfFlatEnv, n_envs=2, seed=0),
        group_size=2,
        dynamic_sampling="resample",
        importance_sampling_level="sequence",
        loss_type="dapo",
        reward_weights={"a": 2.0},
        sync_ref_model=True,
    )
    model.save(tmp_path / "m.zip")
    loaded = GRPO.load(tmp_path / "m.zip", device="cpu")
    for name in ("dynamic_sampling", "importance_sampling_level", "loss_type", "reward_weights", "sync_ref_model"):
        assert getattr(loaded, name) == getattr(model, name)


# --------------------------------------------------------------------- recipes on a user env (issue 23.6)
class NoSeedsEnv(SpeedSafetyEnv):
    """No query_seeds: stages must be measured in timesteps."""


def test_recipes_take_user_rewards_and_timesteps() -> None:
    def safe_speed(metrics):
        return metrics["speed"] * metrics["safe"]

    stages = recipes.run_then_walk(run_reward="key:speed", walk_reward=safe_speed, run_timesteps=16, walk_timesteps=16)
    assert [(s.name, s.epochs, s.timesteps) for s in stages] == [("run", None, 16), ("walk", None, 16)]
    assert stages[1].reward_kwargs is None and stages[1].reanchor and stages[1].resets_optimizer
    model = _model(DummyVecEnv([NoSeedsEnv for _ in range(4)]), group_size=4, batch_size=2)
    callback = StageScheduleCallback(stages)
    model.learn(32, callback=callback)
    assert callback.finished and [name for name, _ in callback.transitions] == ["run", "walk"]
    assert recipes.only_run(run_reward="key:speed", timesteps=8)[0].timesteps == 8
    assert recipes.only_walk(walk_reward=safe_speed, timesteps=8)[0].epochs is None
    assert recipes.walk_and_run(timesteps=8)[0].timesteps == 8
    stages = recipes.run_then_walk(run_reward=["key:speed", "key:safe"], run_reward_weights=[1.0, 2.0], run_timesteps=8)
    assert stages[0].reward_fn.weights == {"speed": 1.0, "safe": 2.0}
    stages = recipes.walk_then_run(deltas=(2.5, 10.0), walk_timesteps=[8, 16], run_reward="key:speed", run_timesteps=24)
    assert [(s.name, s.epochs, s.timesteps) for s in stages] == [("walk_1", None, 8), ("walk_2", None, 16), ("run", None, 24)]
    assert stages[-1].reward == "key:speed"
    with pytest.raises(ValueError, match="walk_timesteps must be one number or one per delta"):
        recipes.walk_then_run(deltas=(2.5, 10.0), walk_timesteps=[8])


def test_plateau_on_an_env_without_query_seeds_names_the_real_cause() -> None:
    model = _model(DummyVecEnv([NoSeedsEnv for _ in range(4)]), group_size=4, batch_size=2)
    stages = recipes.run_then_walk(run_reward="key:speed", walk_reward="key:safe", run_timesteps=16, walk_timesteps=16)
    with pytest.raises(ValueError, match=r"switch=Plateau\(...\) counts its patience.* in epochs .* exposes no query_seeds"):
        model.learn(32, callback=StageScheduleCallback(stages, switch=Plateau("rollout/speed")))


# ---------------------------------------------------------------- the transition's TensorBoard step (23.8)
def test_transition_is_logged_at_the_switch_timestep() -> None:
    model = _model(DummyVecEnv([NoSeedsEnv for _ in range(4)]), group_size=4, batch_size=2)
    out = collecting_logger(model)
    callback = StageScheduleCallback(
        recipes.run_then_walk(run_reward="key:speed", walk_reward="key:safe", run_timesteps=16, walk_timesteps=16)
    )
    model.learn(32, callback=callback)
    switch_step = dict(callback.transitions)["walk"]
    steps = [step for step, row in out.rows if "'run' -> 'walk'" in str(row.get("schedule/transition", ""))]
    assert steps == [switch_step] == [16]
