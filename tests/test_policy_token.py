"""TokenTrajectoryPolicy: the planner-agnostic interface on an autoregressive token planner."""

import copy
import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from planner_checks import OBS_DIM, PLAN_HIGH, PLAN_LOW, PlanBandit, RatioAtUpdateStart, fit_sft, toy_plans

from sb3_rtw.policies import POLICY_ALIASES, TokenTrajectoryPolicy

#: (delta_order, logit_head): the default, the coding of sb3-rtw <= 0.1, and the others
CODINGS = [(2, "gaussian"), (0, "free"), (1, "gaussian"), (2, "free"), (0, "gaussian")]


def make_policy(**kwargs) -> TokenTrajectoryPolicy:
    obs_space = spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32)
    action_space = spaces.Box(PLAN_LOW, PLAN_HIGH, dtype=np.float32)
    kwargs.setdefault("net_arch", [64])
    kwargs.setdefault("hidden_size", 64)
    kwargs.setdefault("n_bins", 32)
    return TokenTrajectoryPolicy(obs_space, action_space, lambda _: 1e-3, **kwargs)


@pytest.fixture(params=CODINGS, ids=[f"order{o}-{h}" for o, h in CODINGS])
def policy(request) -> TokenTrajectoryPolicy:
    th.manual_seed(0)
    delta_order, logit_head = request.param
    return make_policy(delta_order=delta_order, logit_head=logit_head)


def test_alias_and_shapes(policy):
    assert POLICY_ALIASES["TokenPolicy"] is TokenTrajectoryPolicy
    assert policy.n_tokens == 24 and policy.raw_shape == (24,) and policy.raw_dtype == th.long
    obs = th.rand(5, OBS_DIM) * 2 - 1
    with th.no_grad():
        raw, action, log_prob = policy.sample(obs)
    assert raw.shape == (5, 24) and raw.dtype == th.long
    assert action.shape == (5, 8, 3) and log_prob.shape == (5, 24)
    assert all(policy.action_space.contains(a) for a in action.numpy())
    assert th.all((raw >= 0) & (raw < policy.n_bins))
    assert th.equal(action, policy.detokenize(raw))
    assert th.all(log_prob <= 0)


def test_sampling_log_prob_equals_teacher_forced(policy):
    obs = th.rand(40, OBS_DIM) * 2 - 1
    with th.no_grad():
        raw, _, log_prob = policy.sample(obs)
        # re-evaluated in one batch and in uneven minibatches
        full = policy.log_prob(obs, raw)
        parts = th.cat([policy.log_prob(obs[i : i + 7], raw[i : i + 7]) for i in range(0, 40, 7)])
    assert th.allclose(full, log_prob, atol=1e-6, rtol=0)
    assert th.allclose(parts, log_prob, atol=1e-6, rtol=0)
    ratio = th.exp(full.sum(dim=1) - log_prob.sum(dim=1))
    assert th.allclose(ratio, th.ones_like(ratio), atol=1e-5)


def test_kl_is_exact_and_zero_against_itself(policy):
    obs = th.rand(16, OBS_DIM) * 2 - 1
    other = copy.deepcopy(policy)
    with th.no_grad():
        raw, _, _ = policy.sample(obs)
        assert th.allclose(policy.kl(obs, raw, other), th.zeros(16, 24), atol=1e-6)
        for p in other.parameters():
            p.add_(0.05 * th.randn_like(p))
        kl = policy.kl(obs, raw, other)
        assert kl.shape == (16, 24) and th.all(kl >= -1e-7) and kl.sum() > 0
        # the KL of token t is the categorical KL of the two next-token distributions given raw's prefix
        p_logits, q_logits = policy.logits(obs, raw), other.logits(obs, raw)
        for t in (0, 11, 23):
            expected = th.distributions.kl_divergence(
                th.distributions.Categorical(logits=p_logits[:, t]), th.distributions.Categorical(logits=q_logits[:, t])
            )
            assert th.allclose(kl[:, t], expected, atol=1e-5)
    with pytest.raises(TypeError, match="TokenTrajectoryPolicy"):
        policy.kl(obs, raw, make_policy(n_bins=16))
    with pytest.raises(TypeError, match="same tokens"):
        policy.kl(obs, raw, make_policy(delta_order=1 if policy.delta_order != 1 else 2))


def test_entropy(policy):
    obs = th.rand(8, OBS_DIM) * 2 - 1
    with th.no_grad():
        entropy = policy.entropy(obs)
        raw, _, _ = policy.sample(obs)
        log_prob, entropy_along = policy.log_prob_and_entropy(obs, raw)
    assert entropy.shape == (8,) and entropy_along.shape == (8,)
    # the untrained head is broad: close to uniform over the bins
    assert th.all(entropy <= 24 * math.log(policy.n_bins) + 1e-4) and th.all(entropy > 0.8 * 24 * math.log(policy.n_bins))
    assert th.allclose(log_prob, policy.log_prob(obs, raw))


def test_gradient_flows_through_every_module(policy):
    obs = th.rand(8, OBS_DIM) * 2 - 1
    with th.no_grad():
        raw, _, _ = policy.sample(obs)
    policy.log_prob(obs, raw).sum().backward()
    for name, param in policy.named_parameters():
        assert param.grad is not None, name
        assert th.any(param.grad != 0), name
    assert hasattr(policy, "state_embedding") == (policy.delta_order > 0)


def test_deterministic_and_seeded(policy):
    obs = th.rand(6, OBS_DIM) * 2 - 1
    with th.no_grad():
        raw_a, action_a, _ = policy.sample(obs, deterministic=True)
        raw_b, _, _ = policy.sample(obs, deterministic=True)
        # greedy decoding: every token is the argmax given the greedy prefix
        assert th.equal(raw_a, raw_b)
        assert th.equal(policy.logits(obs, raw_a).argmax(dim=-1), raw_a)
        th.manual_seed(3)
        s1 = policy.sample(obs)[0]
        th.manual_seed(3)
        s2 = policy.sample(obs)[0]
        assert th.equal(s1, s2)
    predicted, _ = policy.predict(obs.numpy(), deterministic=True)
    assert predicted.shape == (6, 8, 3)
    np.testing.assert_allclose(predicted, action_a.numpy())


def test_position_tokens_round_trip():
    policy = make_policy(delta_order=0)
    rng = np.random.default_rng(0)
    actions = th.as_tensor(rng.uniform(PLAN_LOW, PLAN_HIGH, size=(50, 8, 3)), dtype=th.float32)
    decoded = policy.detokenize(policy.tokenize(actions))
    half_width = th.as_tensor((PLAN_HIGH - PLAN_LOW) / policy.n_bins / 2)
    assert th.all((decoded - actions).abs() <= half_width + 1e-5)
    # out-of-range values clamp to the edge bins
    edge = policy.tokenize(th.as_tensor(PLAN_HIGH * 2)[None])
    assert th.all(edge == policy.n_bins - 1)


@pytest.mark.parametrize("delta_order", [1, 2])
def test_increment_tokens_round_trip_in_closed_loop(delta_order):
    """Smooth plans decode to within half a bin of the target at every pose: quantisation errors do not accumulate."""
    policy = make_policy(delta_order=delta_order, n_bins=64)
    obs = np.random.default_rng(0).uniform(-1, 1, (50, OBS_DIM)).astype(np.float32)
    plans = th.as_tensor(toy_plans(obs))
    tokens = policy.tokenize(plans)
    assert th.all((tokens > 0) & (tokens < policy.n_bins - 1))  # no bin saturates on these plans
    err = (policy.detokenize(tokens) - plans).abs().reshape(50, -1)
    assert th.all(err <= policy.bin_width / 2 + 1e-5)
    # open-loop quantisation of the increments would drift: the last pose's x error grows past half a bin
    flat = plans.reshape(50, 8, 3)
    inc = th.diff(flat, dim=1, prepend=th.zeros(50, 1, 3))
    quantity = inc if delta_order == 1 else th.diff(inc, dim=1, prepend=th.zeros(50, 1, 3))
    open_loop = policy._quantise(quantity.reshape(50, -1), slice(None))[0]
    drift = (policy.detokenize(open_loop) - plans).abs().reshape(50, -1)
    assert drift.max() > err.max()


def test_acceleration_tokens_decode_by_double_integration():
    policy = make_policy(delta_order=2)
    tokens = th.randint(0, policy.n_bins, (7, 24))
    values = policy.bin_centres.gather(1, tokens.T).T.reshape(7, 8, 3)
    expected = th.cumsum(th.cumsum(values, dim=1), dim=1)
    expected = th.clamp(expected, th.as_tensor(PLAN_LOW), th.as_tensor(PLAN_HIGH))
    assert th.allclose(policy.detokenize(tokens), expected, atol=1e-5)
    # one more bin in the x acceleration of step 3 moves the x of every later pose by (k - 2) bin widths, nothing else
    base = policy.tokenize(th.as_tensor(toy_plans(np.zeros((1, OBS_DIM), np.float32))))
    bumped = base.clone()
    bumped[0, 3 * 3] += 1
    shift = (policy.detokenize(bumped) - policy.detokenize(base))[0]
    width = float(policy.bin_width[3 * 3])
    assert th.allclose(shift[:, 0], th.as_tensor([0, 0, 0, 1, 2, 3, 4, 5], dtype=th.float32) * width, atol=1e-5)
    assert th.all(shift[:, 1:] == 0)


def test_default_increment_bins():
    from sb3_rtw.policies.token import token_bins

    box = spaces.Box(PLAN_LOW, PLAN_HIGH, dtype=np.float32)
    low, width = token_bins(box, 32, delta_order=2)
    centres = low[:, None] + (np.arange(32) + 0.5) * width[:, None]
    # the first step spans the Box's first row, the later ones +-1/8 of it; 0 ("no change") is a bin centre
    first = (PLAN_HIGH[0] - PLAN_LOW[0]) / 32
    np.testing.assert_allclose(width[:3], first, rtol=1e-6)
    np.testing.assert_allclose(width[3:].reshape(7, 3), np.tile(first / 4, (7, 1)), rtol=1e-6)
    assert np.all(np.min(np.abs(centres), axis=1) < 1e-9)
    lo0, w0 = token_bins(box, 32, delta_order=0)  # position bins: uniform over the Box, unshifted
    np.testing.assert_allclose(lo0, PLAN_LOW.reshape(-1))
    np.testing.assert_allclose(w0, (PLAN_HIGH - PLAN_LOW).reshape(-1) / 32, rtol=1e-6)


def test_temperature_tempers_the_policy_but_not_sft():
    th.manual_seed(0)
    cold = make_policy(temperature=0.5)
    warm = make_policy(temperature=1.0)
    warm.load_state_dict(cold.state_dict())
    obs = th.rand(16, OBS_DIM) * 2 - 1
    with th.no_grad():
        raw, _, log_prob = cold.sample(obs)
        assert th.allclose(cold.log_prob(obs, raw), log_prob, atol=1e-6)
        assert th.allclose(cold.logits(obs, raw), 2.0 * warm.logits(obs, raw), atol=1e-5)
        # sharper per-token distributions, the same greedy plan, the same imitation loss
        assert th.all(cold.log_prob_and_entropy(obs, raw)[1] < warm.log_prob_and_entropy(obs, raw)[1])
        assert th.equal(cold.sample(obs, deterministic=True)[0], warm.sample(obs, deterministic=True)[0])
        plans = th.as_tensor(toy_plans(obs.numpy()))
        assert th.allclose(cold.sft_loss(obs, plans), warm.sft_loss(obs, plans))
    with pytest.raises(ValueError, match="temperature"):
        make_policy(temperature=0.0)


def test_custom_bins_and_bad_input():
    policy = make_policy(n_bins=10, bin_low=[0.0, -5.0, -0.5], bin_high=[50.0, 5.0, 0.5], delta_order=0)
    assert th.allclose(policy.bin_centres[0, :2], th.tensor([2.5, 7.5]))
    # increment bins given explicitly: their range, shifted by less than half a bin so that 0 is a centre
    policy = make_policy(n_bins=10, bin_low=[0.0, -5.0, -0.5], bin_high=[50.0, 5.0, 0.5], delta_order=2)
    assert th.allclose(policy.bin_centres[0, :2], th.tensor([2.5, 7.5]))
    assert th.allclose(policy.bin_width[1], th.tensor(1.0)) and policy.bin_centres[1].abs().min() < 1e-6
    assert th.allclose(policy.bin_centres[1, 0], th.tensor(-4.0))
    with pytest.raises(ValueError, match="n_bins"):
        make_policy(n_bins=1)
    with pytest.raises(ValueError, match="delta_order"):
        make_policy(delta_order=3)
    with pytest.raises(ValueError, match="logit_head"):
        make_policy(logit_head="softmax")
    with pytest.raises(ValueError, match="bin_high"):
        make_policy(bin_low=1.0, bin_high=0.0)
    unbounded = spaces.Box(-np.inf, np.inf, (4,))
    with pytest.raises(ValueError, match="bin_low"):
        TokenTrajectoryPolicy(spaces.Box(-1, 1, (3,)), unbounded, lambda _: 1e-3, delta_order=0)
    with pytest.raises(ValueError, match="finite bounds for delta_order"):
        TokenTrajectoryPolicy(spaces.Box(-1, 1, (3,)), unbounded, lambda _: 1e-3)
    with pytest.raises(ValueError, match="action_space"):
        TokenTrajectoryPolicy(spaces.Box(-1, 1, (3,)), spaces.Discrete(3), lambda _: 1e-3)


def test_dict_observations_and_save_load(tmp_path):
    obs_space = spaces.Dict({"a": spaces.Box(-1, 1, (3,)), "b": spaces.Box(-1, 1, (2,))})
    policy = TokenTrajectoryPolicy(obs_space, spaces.Box(-1, 1, (4,)), lambda _: 1e-3, n_bins=8, net_arch=[16])
    assert (policy.n_steps, policy.n_dims) == (1, 4)  # a 1-D Box is one step
    obs = {"a": th.rand(3, 3), "b": th.rand(3, 2)}
    with th.no_grad():
        raw, _, log_prob = policy.sample(obs)
    policy.save(tmp_path / "token.pt")
    loaded = TokenTrajectoryPolicy.load(tmp_path / "token.pt")
    with th.no_grad():
        assert th.allclose(loaded.log_prob(obs, raw), log_prob, atol=1e-6)
    assert loaded.n_bins == 8 and loaded.delta_order == 2 and loaded.logit_head == "gaussian"


def test_weights_of_position_token_policies_load_as_such():
    """Weights saved before delta_order existed (position tokens, free logits, no state embedding) load into a
    default-built policy, which switches to that coding and behaves as the saved one (tests/test_legacy_models.py
    loads a real zip of that version)."""
    th.manual_seed(0)
    legacy = make_policy(delta_order=0, logit_head="free")
    policy = make_policy()
    policy.load_state_dict(legacy.state_dict())
    assert (policy.delta_order, policy.logit_head) == (0, "free")
    obs = th.rand(9, OBS_DIM) * 2 - 1
    with th.no_grad():
        raw = legacy.sample(obs)[0]
        assert th.equal(policy.log_prob(obs, raw), legacy.log_prob(obs, raw))
        assert th.equal(policy.sample(obs, deterministic=True)[1], legacy.sample(obs, deterministic=True)[1])
    # the optimizer now holds exactly the remaining parameters, so a saved optimizer state loads into it
    assert sum(len(g["params"]) for g in policy.optimizer.param_groups) == len(list(policy.parameters()))
    policy.optimizer.load_state_dict(legacy.optimizer.state_dict())


def test_grpo_runs_with_token_policy_and_round_trips(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_rtw.grpo import GRPO

    env = make_vec_env(PlanBandit, n_envs=4, seed=0)
    kwargs = dict(n_bins=32, net_arch=[64], hidden_size=64)
    model = GRPO("TokenPolicy", env, group_size=4, batch_size=8, learning_rate=1e-3, policy_kwargs=kwargs, seed=0)
    assert isinstance(model.policy, TokenTrajectoryPolicy)
    check = RatioAtUpdateStart()
    model.learn(3 * 32, callback=check)
    assert check.checked == 3
    obs = env.reset()
    path = tmp_path / "grpo_token.zip"
    model.save(path)
    loaded = GRPO.load(path, env=env)
    assert isinstance(loaded.policy, TokenTrajectoryPolicy)
    a, _ = model.predict(obs, deterministic=True)
    b, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a, b)
    for p, q in zip(model.policy.parameters(), loaded.policy.parameters(), strict=True):
        assert th.equal(p.detach().cpu(), q.detach().cpu())


def faster_plans(obs: np.ndarray) -> np.ndarray:
    """The toy plans driven 25% faster (x scaled by 1.25)."""
    plans = toy_plans(obs)
    plans[..., 0] *= 1.25
    return plans


class FasterBandit(PlanBandit):
    """PlanBandit whose reward is the -L2 error to :func:`faster_plans` rather than to the imitated toy plans."""

    def step(self, action):
        err = np.linalg.norm(np.asarray(action)[:, :2] - faster_plans(self._obs[None])[0, :, :2], axis=-1).mean()
        return self._obs, -float(err), True, False, {}


def test_sft_then_grpo_moves_the_greedy_plan():
    """SFT on the toy plans, then 10 GRPO updates (8 x 8 samples, learning rate 1e-4, no KL) towards plans 25% faster:
    the greedy plan must cover most of the way. sb3-rtw 0.1's head (position tokens, free logits, soft targets of
    2 bins) closed 9-10% of the gap in this set-up (seeds 0-2), the default head 58-65%."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_rtw.grpo import GRPO

    th.manual_seed(0)
    env = make_vec_env(FasterBandit, n_envs=8, seed=0)
    kwargs = dict(n_bins=32, net_arch=[64], hidden_size=64)
    model = GRPO("TokenPolicy", env, group_size=8, batch_size=8, learning_rate=1e-4, beta=0.0, policy_kwargs=kwargs, seed=0)
    # SFT fits the toy plans and generalises to held-out observations
    _, untrained_l2, sft_l2 = fit_sft(model.policy, steps=150, learning_rate=3e-3)
    assert sft_l2 < 0.1 * untrained_l2 and sft_l2 < 1.5, (untrained_l2, sft_l2)
    obs = np.random.default_rng(1).uniform(-1, 1, (128, OBS_DIM)).astype(np.float32)

    def gap() -> float:
        plans, _ = model.predict(obs, deterministic=True)
        return float(np.linalg.norm(plans[..., :2] - faster_plans(obs)[..., :2], axis=-1).mean())

    before = gap()
    model.learn(10 * 64)
    after = gap()
    assert before > 3.0, before  # the SFT plan is far from the faster one
    assert after < 0.6 * before, (before, after)
