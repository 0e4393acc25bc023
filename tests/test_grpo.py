"""GRPO unit tests: advantages, loss, collection in waves, epochs, reference policy, bad input, NaN safety."""

from __future__ import annotations

import os
import tempfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from sb3_rtw.buffers import GroupRolloutBuffer, group_advantages
from sb3_rtw.grpo import GRPO


class ScoringEnv(gym.Env):
    """One-step scoring env with finite query seeds; reward = -(a - target)^2, metrics in info (the contract shape)."""

    query_seeds = tuple(range(100, 110))

    def __init__(self):
        self.observation_space = spaces.Box(-1, 1, (2,), np.float32)
        self.action_space = spaces.Box(-2, 2, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.target = self.np_random.uniform(-1, 1)
        self.seed_used = -1 if seed is None else seed  # auto-resets and unused slots reset without a seed
        return np.array([self.target, 0.5], np.float32), {}

    def step(self, action):
        err = float((action[0] - self.target) ** 2)
        metrics = {"err": err, "close": float(err < 0.01), "seed": float(self.seed_used)}
        return np.zeros(2, np.float32), -err, True, False, {"metrics": metrics}


class ConstantRewardEnv(ScoringEnv):
    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        return obs, 1.0, terminated, truncated, info


# ------------------------------------------------------------------ advantages
def test_group_advantages_group_batch_none() -> None:
    returns = np.array([[1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 10.0, 10.0]])
    adv, zero = group_advantages(returns, "group", 0.0)
    centred = returns - returns.mean(axis=1, keepdims=True)
    assert np.allclose(adv, centred / returns.std(axis=1, ddof=1, keepdims=True))
    assert not zero.any()
    adv, _ = group_advantages(returns, "batch", 0.0)
    assert np.allclose(adv, centred / returns.std(ddof=1))
    adv, _ = group_advantages(returns, "none")
    assert np.allclose(adv, centred)


def test_equal_reward_groups_give_zero_advantages_and_are_counted() -> None:
    returns = np.array([[0.3, 0.3, 0.3], [1e9, 1e9, 1e9], [0.0, 1.0, 2.0]])
    for scale in ("group", "batch", "none"):
        adv, zero = group_advantages(returns, scale, 1e-4)
        assert np.isfinite(adv).all()
        assert np.all(adv[:2] == 0.0)
        assert zero.tolist() == [True, True, False]


@pytest.mark.parametrize("bad", [np.zeros(4), np.zeros((3, 1))])
def test_group_advantages_bad_shape(bad) -> None:
    with pytest.raises(ValueError, match="returns"):
        group_advantages(bad)


def test_buffer_broadcasts_episode_advantage_to_every_step() -> None:
    buffer = GroupRolloutBuffer(spaces.Box(-1, 1, (2,)), (), th.long, 1)
    # episode 0 has 3 steps, episode 1 has 1 step, episode 2 has 2 steps (interleaved as in a wave)
    for episodes in ([0, 1, 2], [0, 2], [0]):
        k = len(episodes)
        buffer.add(np.zeros((k, 2), np.float32), th.zeros(k, dtype=th.long), th.zeros(k, 1), np.array(episodes))
    buffer.finalize()
    buffer.compute_advantages(np.array([1.0, -2.0, 0.5, 9.0]), group_size=2)
    assert buffer.size == 6
    by_episode = {int(e): float(a) for e, a in zip(buffer.episode_ids, buffer.advantages, strict=True)}
    assert by_episode == {0: 1.0, 1: -2.0, 2: 0.5}
    assert buffer.group_ids.tolist() == [0, 0, 1, 0, 1, 0]
    sizes = [len(b.advantages) for b in buffer.get(4, np.random.default_rng(0))]
    assert sizes == [4, 2]


class Collect(KVWriter):
    """Logger output that keeps every dumped row."""

    def __init__(self):
        self.rows: list[dict] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.rows.append(dict(key_values))


def collecting_logger(model: GRPO) -> Collect:
    out = Collect()
    model.set_logger(Logger(None, [out]))
    return out


# ------------------------------------------------------------------ collection
def _model(env, **kwargs) -> GRPO:
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("device", "cpu")
    return GRPO("RunWalkPolicy", env, **kwargs)


@pytest.mark.parametrize("n_envs,group_size,batch_size", [(1, 2, 3), (3, 4, 2), (8, 4, 2), (5, 8, 1)])
def test_waves_cover_every_episode_and_groups_share_starts(n_envs: int, group_size: int, batch_size: int) -> None:
    env = make_vec_env(ScoringEnv, n_envs=n_envs, seed=0)
    model = _model(env, group_size=group_size, batch_size=batch_size)
    model.learn(batch_size * group_size)  # one update (a smaller budget draws fewer queries)
    assert model.last_group_rewards.shape == (batch_size, group_size)
    seeds = model.last_group_metrics["seed"]
    assert seeds.shape == (batch_size, group_size)
    assert np.all(seeds == seeds[:, :1])  # every member of a group was reset with its query's seed
    assert model.num_timesteps == batch_size * group_size  # one-step episodes: valid transitions only


def test_multistep_episodes_and_discarded_steps() -> None:
    env = make_vec_env("CartPole-v1", n_envs=3, seed=0)
    model = _model(env, group_size=3, batch_size=2)
    out = collecting_logger(model)
    model.learn(1)
    lengths = model.last_group_rewards.reshape(-1)  # CartPole: return == length
    assert model.num_timesteps == int(lengths.sum())
    assert model.rollout_buffer.size == int(lengths.sum())
    values = out.rows[-1]
    assert 0.0 <= values["rollout/discarded_step_frac"] < 1.0
    # every step of an episode carries the episode's group advantage
    buffer = model.rollout_buffer
    adv, _ = group_advantages(model.last_group_rewards, "group", model.advantage_eps)
    assert np.allclose(buffer.advantages.numpy(), adv.reshape(-1)[buffer.episode_ids.numpy()], atol=1e-6)


def test_epochs_iterate_query_seeds_in_shuffled_order() -> None:
    env = make_vec_env(ScoringEnv, n_envs=4, seed=0)
    model = _model(env, group_size=2, batch_size=4, learning_rate=0.0)
    seen: list[int] = []
    epochs: list[tuple[int, float]] = []

    class Record(BaseCallback):
        def _on_rollout_end(self) -> None:
            seen.extend(self.model.last_group_metrics["seed"][:, 0].astype(int).tolist())
            epochs.append((self.model.current_epoch, self.model.epoch_progress))

        def _on_step(self) -> bool:
            return True

    model.learn(8 * 5, callback=Record())  # 5 updates x 4 queries = 2 epochs of 10 seeds
    assert sorted(seen[:10]) == list(range(100, 110)) and sorted(seen[10:20]) == list(range(100, 110))
    assert seen[:10] != seen[10:20]  # reshuffled
    assert epochs[-1] == (2, 2.0)
    assert epochs[0] == (0, pytest.approx(0.4))
    assert epochs[2] == (1, pytest.approx(1.2))


def test_seeds_drawn_from_model_generator_without_query_seeds() -> None:
    def seeds_of(seed: int) -> list[float]:
        env = make_vec_env(lambda: gym.wrappers.TimeLimit(IdentityEnv(3), 1), n_envs=2)
        model = GRPO("MlpPolicy", env, group_size=2, batch_size=3, seed=seed, learning_rate=0.0)
        return model._next_query_seeds(model.env).tolist()

    assert seeds_of(3) == seeds_of(3) and seeds_of(3) != seeds_of(4)


def test_metrics_are_logged_and_exposed() -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=2, seed=0), group_size=4, batch_size=2)
    out = collecting_logger(model)
    model.learn(8)
    values = out.rows[-1]
    for key in ("rollout/err", "rollout/close", "rollout/reward_std", "rollout/frac_reward_zero_std", "rollout/epoch"):
        assert key in values, key
    assert set(model.last_group_metrics) == {"err", "close", "seed"}
    assert model.last_group_metrics["err"].shape == (2, 4)
    assert np.allclose(model.last_group_rewards, -model.last_group_metrics["err"])


def test_logged_train_keys() -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=2, seed=0), group_size=4, batch_size=2, beta=0.1)
    out = collecting_logger(model)
    model.learn(16)
    logs = out.rows[-1]
    for key in (
        "train/policy_loss", "train/kl_ref", "train/kl_ref_exact", "train/approx_kl", "train/clip_fraction",
        "train/entropy", "train/grad_norm", "train/learning_rate", "rollout/ep_rew_mean", "time/fps",
    ):  # fmt: skip
        assert key in logs, key


def test_frac_reward_zero_std_and_no_update_from_equal_rewards() -> None:
    model = _model(make_vec_env(ConstantRewardEnv, n_envs=4, seed=0), group_size=4, batch_size=2, beta=0.0)
    out = collecting_logger(model)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(8)
    assert out.rows[-1]["rollout/frac_reward_zero_std"] == 1.0
    assert all(th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))


def test_env_is_read_fresh_at_every_rollout() -> None:
    """A callback may wrap model.env after setup (the stage-reward wrapper does): the wrapped env must be used."""

    class DoubleReward(VecEnvWrapper):
        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            return obs, rewards * 0.0 + 7.0, dones, infos

    class WrapAtStart(BaseCallback):
        def _on_training_start(self) -> None:
            self.model.env = DoubleReward(self.model.env)

        def _on_step(self) -> bool:
            return True

    model = _model(make_vec_env(ScoringEnv, n_envs=2, seed=0), group_size=2, batch_size=2)
    model.learn(4, callback=WrapAtStart())
    assert np.all(model.last_group_rewards == 7.0)


@pytest.mark.parametrize("verbose", [0, 1])
def test_learn_without_tensorboard_log_creates_no_logger_folder(tmp_path, monkeypatch, capsys, verbose: int) -> None:
    """SB3's default logger would make an empty tempdir/SB3-<date> folder per learn(); GRPO logs without one."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    model = _model(make_vec_env(ScoringEnv, n_envs=2, seed=0), group_size=2, batch_size=1, verbose=verbose)
    model.learn(4)
    model.learn(2, reset_num_timesteps=False)
    assert list(tmp_path.glob("SB3-*")) == []
    assert model.logger.get_dir() is None and not model._custom_logger
    printed = capsys.readouterr().out
    assert ("policy_loss" in printed) == (verbose >= 1)  # SB3's stdout table: a "train/" section, then its keys


def test_tensorboard_log_and_custom_logger_are_kept(tmp_path) -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=2, seed=0), group_size=2, batch_size=1, tensorboard_log=str(tmp_path))
    model.learn(2, tb_log_name="run")
    assert model.logger.get_dir() == str(tmp_path / "run_1") and any((tmp_path / "run_1").iterdir())
    out = collecting_logger(model)
    model.learn(2)
    assert model.logger.output_formats == [out] and out.rows


# ------------------------------------------------------------------ loss
def test_loss_matches_the_equation_by_hand() -> None:
    """One gradient step of GRPO equals the step of the hand-written equation on the same batch."""
    model = _model(make_vec_env(ScoringEnv, n_envs=4, seed=0), group_size=4, batch_size=1, beta=0.3, learning_rate=0.0)
    model.learn(4)
    buffer = model.rollout_buffer
    policy, ref = model.policy, model.ref_policy
    with th.no_grad():
        for p in policy.parameters():
            p.add_(0.05 * th.randn_like(p))  # move away from old / ref so ratio != 1 and kl != 0
    logp = policy.log_prob(buffer.observations, buffer.raw)
    ratio = th.exp(logp - buffer.old_log_prob)
    adv = buffer.advantages[:, None]
    surr = th.min(ratio * adv, th.clamp(ratio, 0.8, 1.2) * adv)
    ref_lp = ref.log_prob(buffer.observations, buffer.raw).detach()
    kl = th.exp(ref_lp - logp) - (ref_lp - logp) - 1
    expected = (-(surr - 0.3 * kl)).mean()
    policy.optimizer.zero_grad()
    expected.backward()
    expected_grads = [p.grad.clone() for p in policy.parameters()]

    captured = {}
    original_step = policy.optimizer.step

    def capture_step(*args, **kwargs):
        captured["grads"] = [p.grad.clone() for p in policy.parameters()]
        return original_step(*args, **kwargs)

    policy.optimizer.step = capture_step
    model.max_grad_norm = None
    model._current_progress_remaining = 1.0
    model.train()
    for got, want in zip(captured["grads"], expected_grads, strict=True):
        assert th.allclose(got, want, atol=1e-6)


@pytest.mark.parametrize("loss_type", ["grpo", "bnpo", "dr_grpo"])
def test_loss_types_aggregate(loss_type: str) -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=2, seed=0), group_size=2, batch_size=1, loss_type=loss_type)
    per_token = th.arange(12, dtype=th.float32).reshape(4, 3)
    got = model._aggregate(per_token, nominal_samples=8, n_tokens=3).item()
    want = {"grpo": per_token.mean(1).mean(), "bnpo": per_token.sum() / 12, "dr_grpo": per_token.sum() / 24}[loss_type]
    assert got == pytest.approx(float(want))


def test_asymmetric_clipping_and_schedules() -> None:
    model = _model(
        make_vec_env(ScoringEnv, n_envs=2, seed=0),
        group_size=2,
        batch_size=1,
        clip_range=LinearSchedule(0.3, 0.1, 1.0),
        clip_range_high=0.28,
        learning_rate=LinearSchedule(1e-3, 0.0, 1.0),
    )
    out = collecting_logger(model)
    model.learn(8)  # 4 updates of 2 samples: progress remaining 0.75, 0.5, 0.25, 0.0 at the updates
    clip = [row["train/clip_range"] for row in out.rows]
    assert clip == pytest.approx([0.3 - 0.2 * f for f in (0.25, 0.5, 0.75, 1.0)])
    assert all(row["train/clip_range_high"] == pytest.approx(0.28) for row in out.rows)
    assert out.rows[-1]["train/learning_rate"] == pytest.approx(0.0)
    assert out.rows[0]["train/learning_rate"] == pytest.approx(0.75e-3)


def test_clip_fraction_counts_ratios_outside_asymmetric_range() -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=4, seed=0), group_size=4, batch_size=1, clip_range=0.1, clip_range_high=0.5)
    out = collecting_logger(model)
    model.learn(4)
    buffer = model.rollout_buffer
    with th.no_grad():
        shift = th.tensor([-0.2, 0.2, 0.3, 0.6]).unsqueeze(1)  # ratios e^-0.2 (< 0.9), e^0.2, e^0.3 (in), e^0.6 (> 1.5)
        buffer.old_log_prob = model.policy.log_prob(buffer.observations, buffer.raw) - shift
    model.max_grad_norm = None
    model.learning_rate = 0.0
    model._setup_lr_schedule()
    model.train()
    model.logger.dump()
    assert out.rows[-1]["train/clip_fraction"] == pytest.approx(0.5)


def test_large_log_ratios_are_clamped() -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=2, seed=0), group_size=2, batch_size=1, beta=0.1)
    model.learn(2)
    model.rollout_buffer.old_log_prob -= 1e4  # an absurd old log-prob: ratio would overflow without the clamp
    model.train()
    assert all(th.isfinite(p).all() for p in model.policy.parameters())


# ------------------------------------------------------------------ reference policy
def test_reference_policy_setup_and_reanchor() -> None:
    env = make_vec_env(ScoringEnv, n_envs=2, seed=0)
    assert _model(env, beta=0.0).ref_policy is None
    model = _model(env, beta=0.04, group_size=2, batch_size=2, learning_rate=1e-2)
    ref_before = [p.clone() for p in model.ref_policy.parameters()]
    assert all(not p.requires_grad for p in model.ref_policy.parameters())
    model.learn(20)
    assert all(th.equal(a, b) for a, b in zip(ref_before, model.ref_policy.parameters(), strict=True))
    assert not all(th.equal(a, b) for a, b in zip(model.policy.parameters(), model.ref_policy.parameters(), strict=True))
    model.reanchor_reference()
    assert all(th.equal(a, b) for a, b in zip(model.policy.parameters(), model.ref_policy.parameters(), strict=True))

    no_ref = _model(env, beta=0.0)
    no_ref.reanchor_reference()
    assert no_ref.ref_policy is not None and no_ref.ref_policy is not no_ref.policy


def test_beta_may_change_between_updates() -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=2, seed=0), beta=0.0, group_size=2, batch_size=1)
    out = collecting_logger(model)
    model.learn(2)
    assert "train/kl_ref" not in out.rows[-1]
    model.beta = 0.5
    with pytest.warns(UserWarning, match="reference"):
        model.learn(2, reset_num_timesteps=False)
    assert model.ref_policy is not None
    assert out.rows[-1]["train/beta"] == 0.5
    assert "train/kl_ref" in out.rows[-1]


def test_exact_kl_estimator_trains() -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=2, seed=0), beta=0.2, kl_estimator="exact", group_size=2, batch_size=2)
    out = collecting_logger(model)
    model.learn(8)
    assert out.rows[-1]["train/kl_ref_exact"] >= 0.0


# ------------------------------------------------------------------ bad input / NaN safety
@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(group_size=1), "group_size"),
        (dict(group_size=2.5), "group_size"),
        (dict(batch_size=0), "batch_size"),
        (dict(clip_range=0.0), "clip_range"),
        (dict(clip_range=-0.1), "clip_range"),
        (dict(clip_range_high=0.0), "clip_range_high"),
        (dict(beta=-0.01), "beta"),
        (dict(loss_type="ppo"), r"loss_type must be one of \('grpo', 'bnpo', 'dr_grpo', 'dapo'\)"),
        (dict(scale_rewards="std"), r"scale_rewards must be one of \('group', 'batch', 'none'\)"),
        (dict(n_epochs=0), "n_epochs"),
        (dict(minibatch_size=0), "minibatch_size"),
        (dict(kl_estimator="k1"), "kl_estimator"),
        (dict(replay="copy"), "replay"),
        (dict(max_grad_norm=0.0), "max_grad_norm"),
        (dict(advantage_eps=-1.0), "advantage_eps"),
    ],
)
def test_bad_input(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        _model(make_vec_env(ScoringEnv, n_envs=1), **kwargs)


def test_non_planner_policy_is_refused() -> None:
    from stable_baselines3.common.policies import ActorCriticPolicy

    with pytest.raises(TypeError, match="PlannerPolicy"):
        GRPO(ActorCriticPolicy, make_vec_env(ScoringEnv, n_envs=1))


class NaNRewardEnv(ScoringEnv):
    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        return obs, float("nan"), terminated, truncated, info


def test_nan_loss_raises_naming_the_update_and_weights_unchanged() -> None:
    model = _model(make_vec_env(NaNRewardEnv, n_envs=2, seed=0), group_size=2, batch_size=1)
    before = [p.detach().clone() for p in model.policy.parameters()]
    with pytest.raises(RuntimeError, match=r"non-finite.*update 1"):
        model.learn(2)
    assert all(th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))


def test_nan_weights_are_never_saved(tmp_path) -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=1), group_size=2, batch_size=1)
    path = tmp_path / "model.zip"
    model.save(path)
    size = path.stat().st_size
    with th.no_grad():
        next(model.policy.parameters()).fill_(float("nan"))
    with pytest.raises(ValueError, match="non-finite"):
        model.save(path)
    assert path.stat().st_size == size
    GRPO.load(path)  # the previous file is intact


def test_save_is_atomic(tmp_path, monkeypatch) -> None:
    """A crash in the middle of writing leaves the existing file intact and no temporary file behind."""
    import stable_baselines3.common.base_class as base_class

    model = _model(make_vec_env(ScoringEnv, n_envs=1), group_size=2, batch_size=1)
    path = tmp_path / "model.zip"
    model.save(path)
    original = path.read_bytes()

    def crash(save_path, *args, **kwargs):
        with open(save_path, "wb") as f:
            f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(base_class, "save_to_zip_file", crash)
    with pytest.raises(KeyboardInterrupt):
        model.save(path)
    assert path.read_bytes() == original
    assert os.listdir(tmp_path) == ["model.zip"]


def test_save_without_suffix_appends_zip(tmp_path) -> None:
    model = _model(make_vec_env(ScoringEnv, n_envs=1), group_size=2, batch_size=1)
    model.save(tmp_path / "sub" / "model")
    assert (tmp_path / "sub" / "model.zip").exists()
    assert sorted(os.listdir(tmp_path / "sub")) == ["model.zip"]


def test_clone_mode_trains_on_identity_env() -> None:
    env = DummyVecEnv([lambda: gym.wrappers.TimeLimit(IdentityEnv(4), 1)] * 3)
    model = GRPO("MlpPolicy", env, group_size=4, batch_size=2, seed=0)
    model.learn(8)
    assert model._replay.mode == "clone"


def _heads() -> list:
    from sb3_rtw.policies import DiffusionTrajectoryPolicy, RunWalkPolicy, TokenTrajectoryPolicy

    obs_space, plan = spaces.Box(-1.0, 1.0, (6,), np.float32), spaces.Box(-1.0, 1.0, (8, 3), np.float32)
    return [
        lambda: RunWalkPolicy(obs_space, plan, lambda _: 1e-3, net_arch=[16]),  # smooth noise
        lambda: RunWalkPolicy(obs_space, plan, lambda _: 1e-3, net_arch=[16], noise="independent"),
        lambda: RunWalkPolicy(obs_space, spaces.MultiDiscrete([3, 4]), lambda _: 1e-3, net_arch=[16]),
        lambda: TokenTrajectoryPolicy(obs_space, plan, lambda _: 1e-3, net_arch=[16], n_bins=8),
        lambda: DiffusionTrajectoryPolicy(obs_space, plan, lambda _: 1e-3, net_arch=[16]),
    ]


@pytest.mark.parametrize("head", range(5), ids=["smooth", "independent", "categorical", "token", "diffusion"])
def test_log_prob_entropy_and_kl_equal_the_separate_calls(head: int) -> None:
    """GRPO's update takes the logged exact KL from the loss's forward pass (log_prob_entropy_and_kl): the same values
    as log_prob_and_entropy and kl called apart, the log-probabilities with their gradient, the KL without."""
    th.manual_seed(0)
    policy, other = _heads()[head](), _heads()[head]()
    obs = th.rand(12, 6) * 2 - 1
    with th.no_grad():
        raw, _, _ = policy.sample(obs)
    log_prob, entropy, kl = policy.log_prob_entropy_and_kl(obs, raw, other)
    apart_log_prob, apart_entropy = policy.log_prob_and_entropy(obs, raw)
    assert th.equal(log_prob, apart_log_prob) and th.equal(entropy, apart_entropy)
    assert th.equal(kl, policy.kl(obs, raw, other)) and not kl.requires_grad and (kl > 0).all()
    assert log_prob.requires_grad
    with pytest.raises(TypeError, match="kl needs"):
        policy.log_prob_entropy_and_kl(obs, raw, _heads()[(head + 3) % 5]())


@pytest.mark.parametrize("minibatch_size", [None, 4])
def test_logged_exact_kl_reuses_the_reference_outputs_where_the_whole_batch_is_one_step(monkeypatch, minibatch_size) -> None:
    """With one gradient step over the whole batch, the reference runs once per update (for its log-probabilities) and
    the logged exact KL is computed from those outputs; the weights and the logged KL are those of running it twice."""
    from sb3_rtw.policies import RunWalkPolicy

    def train(share: bool) -> tuple[list[int], list[dict], th.Tensor]:
        if not share:
            monkeypatch.setattr(RunWalkPolicy, "distribution_outputs", lambda self, obs, raw: None)
        model = _model(make_vec_env(ScoringEnv, n_envs=4, seed=0), group_size=4, batch_size=2, beta=0.1,
                       minibatch_size=minibatch_size, n_epochs=2)  # fmt: skip
        out = collecting_logger(model)
        calls = []
        head = model.ref_policy._head_output
        monkeypatch.setattr(model.ref_policy, "_head_output", lambda obs: calls.append(len(obs)) or head(obs))
        model.learn(24)
        monkeypatch.undo()
        return calls, out.rows, th.cat([p.detach().flatten() for p in model.policy.parameters()])

    calls_shared, logs_shared, weights_shared = train(True)
    calls, logs, weights = train(False)
    assert th.equal(weights_shared, weights)
    for shared, apart in zip(logs_shared, logs, strict=True):
        assert shared["train/kl_ref_exact"] == pytest.approx(apart["train/kl_ref_exact"], rel=1e-5, abs=1e-9)
    if minibatch_size is None:  # 3 updates of 8 samples: one reference pass each instead of 1 + 2 epochs
        assert calls_shared == [8] * 3 and calls == [8] * 9
    else:  # minibatches of 4: the reference runs for every minibatch, as before
        assert calls_shared == calls
