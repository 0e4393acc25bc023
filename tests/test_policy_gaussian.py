"""RunWalkPolicy: the PlannerPolicy contract for the Gaussian and categorical heads."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor, NatureCNN

from sb3_rtw.policies import POLICY_ALIASES, CnnPolicy, MultiInputPolicy, PlannerPolicy, RunWalkPolicy
from sb3_rtw.policies.gaussian import smooth_noise_basis


def lr(_: float) -> float:
    return 1e-3


ACTION_SPACES = [
    spaces.Box(-2.0, 3.0, (4,), np.float32),
    spaces.Box(-1.0, 1.0, (8, 3), np.float32),
    spaces.Discrete(5),
    spaces.Discrete(3, start=2),
    spaces.MultiDiscrete([3, 4]),
    spaces.MultiBinary(3),
]
OBS_SPACE = spaces.Box(-1.0, 1.0, (6,), np.float32)


@pytest.fixture(params=ACTION_SPACES, ids=lambda s: f"{type(s).__name__}{s.shape}")
def policy(request) -> RunWalkPolicy:
    th.manual_seed(0)
    return RunWalkPolicy(OBS_SPACE, request.param, lr)


def test_contract_shapes_and_dtypes(policy: RunWalkPolicy) -> None:
    assert isinstance(policy, PlannerPolicy)
    obs = th.rand(7, 6) * 2 - 1
    raw, action, log_prob = policy.sample(obs)
    assert raw.shape == (7, *policy.raw_shape)
    assert raw.dtype == policy.raw_dtype
    assert action.shape == (7, *policy.action_space.shape)
    assert log_prob.shape == (7, policy.n_tokens) == (7, 1)
    assert all(policy.action_space.contains(a) for a in _to_space(policy.action_space, action.numpy()))
    assert policy.entropy(obs).shape == (7,)
    assert policy.kl(obs, raw, policy).shape == (7, 1)


def _to_space(space: spaces.Space, actions: np.ndarray) -> list:
    if isinstance(space, spaces.Box):
        return [a.astype(space.dtype) for a in actions]
    if isinstance(space, spaces.Discrete):
        return [np.int64(a) for a in actions]
    return [a.astype(space.dtype) for a in actions]


def test_log_prob_of_sample_is_reproduced(policy: RunWalkPolicy) -> None:
    obs = th.randn(16, 6)
    raw, _, log_prob = policy.sample(obs)
    assert th.allclose(policy.log_prob(obs, raw), log_prob, atol=1e-6)


def test_kl_to_itself_is_zero_and_positive_to_another(policy: RunWalkPolicy) -> None:
    obs = th.randn(16, 6)
    raw, _, _ = policy.sample(obs)
    assert th.allclose(policy.kl(obs, raw, policy), th.zeros(16, 1), atol=1e-6)
    other = RunWalkPolicy(OBS_SPACE, policy.action_space, lr)
    with th.no_grad():
        for p in other.parameters():
            p.add_(0.5 * th.randn_like(p))
    kl = policy.kl(obs, raw, other)
    assert (kl > 0).all()


def test_exact_kl_matches_monte_carlo(policy: RunWalkPolicy) -> None:
    """The exact KL equals the mean of log p - log q over samples of p (and the k3 estimator is unbiased)."""
    other = RunWalkPolicy(OBS_SPACE, policy.action_space, lr)
    with th.no_grad():
        for p in other.parameters():
            p.add_(0.3 * th.randn_like(p))
    obs = th.randn(1, 6).repeat(20000, 1)
    with th.no_grad():
        raw, _, log_p = policy.sample(obs)
        log_q = other.log_prob(obs, raw)
        exact = policy.kl(obs[:1], raw[:1], other).item()
        mc = (log_p - log_q).mean().item()
        k3 = (th.exp(log_q - log_p) - (log_q - log_p) - 1).mean().item()
    assert mc == pytest.approx(exact, rel=0.1, abs=0.02)
    assert k3 == pytest.approx(exact, rel=0.1, abs=0.02)


def test_gaussian_raw_is_unclipped_and_action_clipped() -> None:
    space = spaces.Box(-0.1, 0.1, (3,), np.float32)
    policy = RunWalkPolicy(OBS_SPACE, space, lr, log_std_init=1.0)
    raw, action, _ = policy.sample(th.zeros(256, 6))
    assert raw.abs().max() > 0.1  # std e^1 >> the bounds: raw leaves the box
    assert action.abs().max() <= 0.1 + 1e-7


def test_action_scale_box_maps_unit_raw_onto_bounds() -> None:
    space = spaces.Box(np.array([0.0, -50.0], np.float32), np.array([80.0, 50.0], np.float32))
    policy = RunWalkPolicy(OBS_SPACE, space, lr, action_scale="box")
    raw = th.tensor([[-1.0, 0.0], [1.0, 1.0], [0.0, -1.0], [3.0, -3.0]])
    action = policy.raw_to_action(raw)
    assert th.allclose(action, th.tensor([[0.0, 0.0], [80.0, 50.0], [40.0, -50.0], [80.0, -50.0]]))
    inside = th.tensor([[12.0, -7.0]])
    assert th.allclose(policy.raw_to_action(policy.action_to_raw(inside)), inside)
    scaled = RunWalkPolicy(OBS_SPACE, space, lr, action_scale=10.0)
    assert th.allclose(scaled.raw_to_action(th.tensor([[1.0, -2.0]])), th.tensor([[10.0, -20.0]]))


@pytest.mark.parametrize("bad", ["meters", -1.0, 0.0])
def test_bad_action_scale(bad) -> None:
    with pytest.raises(ValueError, match="action_scale"):
        RunWalkPolicy(OBS_SPACE, spaces.Box(-1, 1, (2,)), lr, action_scale=bad)


def test_unsupported_action_space() -> None:
    with pytest.raises(ValueError, match="action_space"):
        RunWalkPolicy(OBS_SPACE, spaces.Tuple((spaces.Discrete(2), spaces.Discrete(2))), lr)


def test_deterministic_sample_is_the_mode() -> None:
    box = RunWalkPolicy(OBS_SPACE, spaces.Box(-5, 5, (2,)), lr)
    obs = th.randn(4, 6)
    raw1, _, _ = box.sample(obs, deterministic=True)
    raw2, _, _ = box.sample(obs, deterministic=True)
    assert th.equal(raw1, raw2)
    assert th.allclose(raw1, box.distribution(obs).mean)
    cat = RunWalkPolicy(OBS_SPACE, spaces.Discrete(4), lr)
    raw, _, _ = cat.sample(obs, deterministic=True)
    assert th.equal(raw, cat.distribution(obs)[0].probs.argmax(dim=1))


@pytest.mark.parametrize("space", [spaces.Box(-1, 1, (2,)), spaces.Discrete(3), spaces.MultiDiscrete([2, 3])])
def test_sft_loss_is_nll_and_fits_targets(space: spaces.Space) -> None:
    th.manual_seed(1)
    policy = RunWalkPolicy(OBS_SPACE, space, lambda _: 1e-2)
    obs = th.randn(64, 6)
    if isinstance(space, spaces.Box):
        targets = th.tanh(obs[:, :2])
    elif isinstance(space, spaces.Discrete):
        targets = (obs[:, 0] > 0).long() + (obs[:, 1] > 0).long()
    else:
        targets = th.stack([(obs[:, 0] > 0).long(), (obs[:, 1] > 0).long() * 2], dim=1)
    nll = -policy.log_prob(obs, policy.action_to_raw(targets)).mean()
    assert policy.sft_loss(obs, targets).item() == pytest.approx(nll.item(), rel=1e-6)
    before = policy.sft_loss(obs, targets).item()
    for _ in range(200):
        loss = policy.sft_loss(obs, targets)
        policy.optimizer.zero_grad()
        loss.backward()
        policy.optimizer.step()
    assert policy.sft_loss(obs, targets).item() < before - 0.5


def test_gaussian_entropy_closed_form() -> None:
    policy = RunWalkPolicy(OBS_SPACE, spaces.Box(-1, 1, (3,)), lr, log_std_init=-0.5)
    expected = 3 * (0.5 * np.log(2 * np.pi * np.e) - 0.5)
    assert policy.entropy(th.zeros(2, 6)).detach().numpy() == pytest.approx([expected, expected], rel=1e-5)


def test_features_extractor_picked_by_observation_space() -> None:
    image = spaces.Box(0, 255, (3, 36, 36), np.uint8)
    dict_space = spaces.Dict({"vec": OBS_SPACE, "img": image})
    assert isinstance(RunWalkPolicy(OBS_SPACE, spaces.Discrete(2), lr).features_extractor, FlattenExtractor)
    assert isinstance(RunWalkPolicy(image, spaces.Discrete(2), lr).features_extractor, NatureCNN)
    assert isinstance(RunWalkPolicy(dict_space, spaces.Discrete(2), lr).features_extractor, CombinedExtractor)
    assert isinstance(CnnPolicy(image, spaces.Discrete(2), lr).features_extractor, NatureCNN)
    assert isinstance(MultiInputPolicy(dict_space, spaces.Discrete(2), lr).features_extractor, CombinedExtractor)
    policy = MultiInputPolicy(dict_space, spaces.Box(-1, 1, (2,)), lr)
    obs = {"vec": th.zeros(3, 6), "img": th.zeros(3, 3, 36, 36, dtype=th.uint8)}
    _raw, action, log_prob = policy.sample(obs)
    assert action.shape == (3, 2) and log_prob.shape == (3, 1)


def test_net_arch_accepts_ppo_style_dict() -> None:
    policy = RunWalkPolicy(OBS_SPACE, spaces.Discrete(2), lr, net_arch=dict(pi=[32], vf=[128, 128]))
    assert policy.net_arch == [32]
    assert policy.action_net.in_features == 32


def test_aliases() -> None:
    assert POLICY_ALIASES["RunWalkPolicy"] is RunWalkPolicy
    assert POLICY_ALIASES["MlpPolicy"] is RunWalkPolicy
    assert POLICY_ALIASES["CnnPolicy"] is CnnPolicy
    assert POLICY_ALIASES["MultiInputPolicy"] is MultiInputPolicy


def test_policy_save_load_roundtrip(tmp_path) -> None:
    policy = RunWalkPolicy(OBS_SPACE, spaces.Box(-1, 1, (2,)), lr, net_arch=[16], log_std_init=-1.0, action_scale="box")
    policy.save(str(tmp_path / "policy.pth"))
    loaded = RunWalkPolicy.load(str(tmp_path / "policy.pth"))
    obs = np.zeros((1, 6), np.float32)
    assert np.allclose(policy.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert loaded.net_arch == [16] and loaded.action_scale == "box"


# ------------------------------------------------------------------ smooth noise (trajectory actions)

PLAN_SPACE = spaces.Box(-1.0, 1.0, (8, 3), np.float32)


def _smooth_policy(seed: int = 0, **kwargs) -> RunWalkPolicy:
    th.manual_seed(seed)
    policy = RunWalkPolicy(OBS_SPACE, PLAN_SPACE, lr, log_std_init=-1.0, **kwargs)
    with th.no_grad():
        policy.log_std.add_(0.3 * th.randn_like(policy.log_std))  # a different scale per (step, coordinate)
    return policy


@pytest.mark.parametrize("order", [1, 2, 3])
def test_smooth_noise_basis(order) -> None:
    basis = smooth_noise_basis(8, order).double()
    assert th.equal(basis, th.tril(basis)) and (th.diagonal(basis) > 0).all()
    assert basis[-1].norm().item() == pytest.approx(1.0)
    ones = th.tril(th.ones(8, 8, dtype=th.float64))
    integrator = th.linalg.matrix_power(ones, order)
    th.testing.assert_close(basis, integrator / integrator[-1].norm())
    with pytest.raises(ValueError, match="noise_order"):
        smooth_noise_basis(8, 0)


def test_noise_resolution_and_bad_input() -> None:
    assert RunWalkPolicy(OBS_SPACE, PLAN_SPACE, lr).noise_kind == "smooth"  # "auto" on a trajectory
    assert RunWalkPolicy(OBS_SPACE, PLAN_SPACE, lr, noise="independent").noise_kind == "independent"
    assert RunWalkPolicy(OBS_SPACE, spaces.Box(-1, 1, (4,)), lr).noise_kind == "independent"
    assert RunWalkPolicy(OBS_SPACE, spaces.Discrete(3), lr).noise_kind == "independent"
    with pytest.raises(ValueError, match="noise must be one of"):
        RunWalkPolicy(OBS_SPACE, PLAN_SPACE, lr, noise="pink")
    with pytest.raises(ValueError, match=r"noise='smooth' needs a trajectory"):
        RunWalkPolicy(OBS_SPACE, spaces.Box(-1, 1, (4,)), lr, noise="smooth")
    with pytest.raises(ValueError, match="noise_order"):
        RunWalkPolicy(OBS_SPACE, PLAN_SPACE, lr, noise_order=0)
    with pytest.raises(TypeError, match="same head"):
        _smooth_policy().kl(th.zeros(2, 6), th.zeros(2, 8, 3), RunWalkPolicy(OBS_SPACE, PLAN_SPACE, lr, noise="independent"))


@pytest.mark.parametrize("order", [1, 2])
def test_smooth_log_prob_is_the_exact_gaussian_density(order) -> None:
    """log_prob equals the density of the full-covariance Gaussian over each coordinate's trajectory."""
    policy = _smooth_policy(noise_order=order)
    obs = th.randn(5, 6)
    raw, _, log_prob = policy.sample(obs)
    mean = policy.raw_mean(obs).double()
    std = policy.log_std.exp().reshape(8, 3).double()
    basis = policy.noise_basis.double()
    expected = th.zeros(5, dtype=th.float64)
    for d in range(3):
        scale = basis * std[:, d]
        gaussian = th.distributions.MultivariateNormal(mean[:, :, d], covariance_matrix=scale @ scale.T)
        expected += gaussian.log_prob(raw[:, :, d].double())
    th.testing.assert_close(log_prob[:, 0].double(), expected, rtol=1e-5, atol=1e-3)
    th.testing.assert_close(policy.log_prob(obs, raw), log_prob)


def test_smooth_entropy_kl_and_whitening_match_monte_carlo() -> None:
    policy, other = _smooth_policy(0), _smooth_policy(1)
    obs = th.randn(1, 6).repeat(40000, 1)
    with th.no_grad():
        raw, _, log_p = policy.sample(obs)
        assert policy.entropy(obs[:1]).item() == pytest.approx(-log_p.mean().item(), rel=0.02, abs=0.1)
        kl = policy.kl(obs[:1], raw[:1], other).item()
        assert (log_p - other.log_prob(obs, raw)).mean().item() == pytest.approx(kl, rel=0.05)
        assert th.allclose(policy.kl(obs[:4], raw[:4], policy), th.zeros(4, 1), atol=1e-4)
        # the white-noise coordinates of a sample minus the mean are independent with std exp(log_std)
        white = policy.whiten(raw - policy.raw_mean(obs))
        th.testing.assert_close(white.std(dim=0), policy.log_std.exp(), rtol=0.03, atol=0.0)
        corr = th.corrcoef(white[:, :6].T) - th.eye(6)
        assert corr.abs().max() < 0.03


def test_smooth_samples_move_less_from_step_to_step() -> None:
    """With one scale everywhere, independent noise jumps from pose to pose; smooth noise drifts."""
    obs = th.zeros(20000, 6)
    spreads = {}
    for noise in ("independent", "smooth"):
        policy = RunWalkPolicy(OBS_SPACE, PLAN_SPACE, lr, log_std_init=-1.0, noise=noise)
        with th.no_grad():
            noise_part = policy.sample(obs)[0] - policy.raw_mean(obs)
        spreads[noise] = (noise_part[:, 1:] - noise_part[:, :-1]).std().item()
    assert spreads["smooth"] < 0.3 * spreads["independent"]


def test_smooth_sft_loss_is_the_marginal_nll() -> None:
    policy = _smooth_policy()
    obs, targets = th.randn(16, 6), th.rand(16, 8, 3) * 1.6 - 0.8
    dist = policy.distribution(obs)
    marginal = th.distributions.Normal(policy.raw_mean(obs), dist.variance.transpose(1, 2).sqrt())
    expected = -marginal.log_prob(policy.action_to_raw(targets)).sum(dim=(1, 2)).mean()
    th.testing.assert_close(policy.sft_loss(obs, targets), expected)


def test_grpo_ratio_is_one_at_update_start_with_smooth_noise() -> None:
    from planner_checks import PlanBandit, RatioAtUpdateStart
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_rtw import GRPO

    env = DummyVecEnv([PlanBandit for _ in range(4)])
    model = GRPO("RunWalkPolicy", env, group_size=4, batch_size=4, n_epochs=2, minibatch_size=8, beta=0.04, seed=0)
    assert model.policy.noise_kind == "smooth"
    check = RatioAtUpdateStart()
    model.learn(3 * 16, callback=check)
    assert check.checked == 3


def test_models_saved_before_the_noise_option_keep_independent_noise(tmp_path) -> None:
    from planner_checks import PlanBandit
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_rtw import GRPO

    env = DummyVecEnv([PlanBandit])
    model = GRPO("RunWalkPolicy", env, group_size=2, batch_size=1, policy_kwargs={"net_arch": [8]})
    assert model.policy_kwargs["noise"] == "auto" and model.policy.noise_kind == "smooth"
    model.save(tmp_path / "new.zip")
    assert GRPO.load(tmp_path / "new.zip").policy.noise_kind == "smooth"
    legacy = os.path.join(os.path.dirname(__file__), "data", "legacy_models", "legacy_RunWalkPolicy.zip")
    assert GRPO.load(legacy, device="cpu").policy.noise_kind == "independent"
