"""Behaviour cloning (sb3_rtw.sft): demonstrations from reset info, the loss going down, held-out error, bad input."""

from __future__ import annotations

import types

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_rtw.policies.gaussian import RunWalkPolicy
from sb3_rtw.sft import behaviour_cloning, collect_demonstrations, fit_noise_scale

OBS_DIM = 6
_W = np.random.default_rng(123).normal(size=(8 * 3, OBS_DIM)) * 0.4


class ExpertInfoEnv(gym.Env):
    """One-step env: the observation is drawn from the reset seed, the expert action (a linear map of it) is in the info."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self.action_space = spaces.Box(-5.0, 5.0, (8, 3), np.float32)
        self._obs = np.zeros(OBS_DIM, np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._obs = self.np_random.normal(size=OBS_DIM).astype(np.float32)
        expert = np.clip(_W @ self._obs, -4.9, 4.9).reshape(8, 3).astype(np.float32)
        return self._obs, {"human_plan": expert}

    def step(self, action):
        return self._obs, 0.0, True, False, {}


def _model(seed: int = 0, **policy_kwargs) -> types.SimpleNamespace:
    """The two things behaviour_cloning needs from a model: ``policy`` and ``seed`` (a GRPO model has both)."""
    th.manual_seed(seed)
    env = ExpertInfoEnv()
    policy = RunWalkPolicy(env.observation_space, env.action_space, lambda _: 1e-3, net_arch=[64, 64], **policy_kwargs)
    return types.SimpleNamespace(policy=policy, seed=seed)


def test_collect_demonstrations_reads_reset_info():
    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, [3, 4, 5])
    assert obs.shape == (3, OBS_DIM) and actions.shape == (3, 8, 3)
    again, info = env.reset(seed=4)
    np.testing.assert_array_equal(obs[1], again)
    np.testing.assert_array_equal(actions[1], info["human_plan"])


def test_collect_demonstrations_vec_env_matches_single_env():
    seeds = list(range(10, 17))  # 7 seeds over 3 sub-envs: the last chunk is padded
    venv = DummyVecEnv([ExpertInfoEnv for _ in range(3)])
    obs_v, act_v = collect_demonstrations(venv, seeds)
    obs_s, act_s = collect_demonstrations(ExpertInfoEnv(), seeds)
    np.testing.assert_allclose(obs_v, obs_s)
    np.testing.assert_allclose(act_v, act_s)


def test_collect_demonstrations_missing_key():
    with pytest.raises(KeyError, match="expert_plan"):
        collect_demonstrations(ExpertInfoEnv(), [0], expert_key="expert_plan")
    with pytest.raises(ValueError, match="seeds"):
        collect_demonstrations(ExpertInfoEnv(), [])


def test_behaviour_cloning_lowers_held_out_error():
    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, range(600))
    val = collect_demonstrations(env, range(1000, 1100))
    model = _model(action_scale="box")
    history = behaviour_cloning(
        model, obs, actions, epochs=25, batch_size=64, learning_rate=3e-3, progress_bar=False, validation=val
    )
    assert len(history["loss"]) == len(history["val_loss"]) == len(history["val_l2"]) == 25
    assert history["loss"][-1] < history["loss"][0]
    assert history["val_l2"][-1] < 0.3 * history["val_l2"][0]
    # the deterministic plan of the cloned policy is close to the expert's on held-out seeds
    obs_t = th.as_tensor(val[0])
    with th.no_grad():
        _, plan, _ = model.policy.sample(obs_t, deterministic=True)
    err = np.linalg.norm(plan.numpy() - val[1], axis=-1).mean()
    assert err == pytest.approx(history["val_l2"][-1], rel=1e-4)
    assert err < 0.5


def test_behaviour_cloning_is_seeded():
    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, range(100))
    params = []
    for _ in range(2):
        model = _model(seed=7, action_scale="box")
        behaviour_cloning(model, obs, actions, epochs=2, batch_size=32, progress_bar=False)
        params.append(th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().clone())
    th.testing.assert_close(params[0], params[1])


def test_behaviour_cloning_reanchors_reference_and_logs(tmp_path):
    from stable_baselines3.common.logger import configure

    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, range(64))
    model = _model()
    calls = []
    model.reanchor_reference = lambda: calls.append(True)
    logger = configure(str(tmp_path), ["csv"])
    behaviour_cloning(model, obs, actions, epochs=3, progress_bar=True, logger=logger, validation=(obs[:8], actions[:8]))
    logger.close()
    assert calls == [True]
    lines = (tmp_path / "progress.csv").read_text().strip().splitlines()
    assert "sft/loss" in lines[0] and "sft/val_l2" in lines[0] and len(lines) == 4


def test_behaviour_cloning_dict_observations():
    space = spaces.Dict(
        {"a": spaces.Box(-np.inf, np.inf, (3,), np.float32), "b": spaces.Box(-np.inf, np.inf, (3,), np.float32)}
    )
    action_space = spaces.Box(-5.0, 5.0, (8, 3), np.float32)
    policy = RunWalkPolicy(space, action_space, lambda _: 1e-3, net_arch=[32])
    rng = np.random.default_rng(0)
    obs = {"a": rng.normal(size=(50, 3)).astype(np.float32), "b": rng.normal(size=(50, 3)).astype(np.float32)}
    actions = np.clip(rng.normal(size=(50, 8, 3)), -4, 4).astype(np.float32)
    history = behaviour_cloning(types.SimpleNamespace(policy=policy, seed=0), obs, actions, epochs=3, progress_bar=False)
    assert history["loss"][-1] < history["loss"][0]


def test_behaviour_cloning_bad_input():
    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, range(10))
    model = _model()
    with pytest.raises(ValueError, match="epochs"):
        behaviour_cloning(model, obs, actions, epochs=0)
    with pytest.raises(ValueError, match="batch_size"):
        behaviour_cloning(model, obs, actions, batch_size=0)
    with pytest.raises(ValueError, match="learning_rate"):
        behaviour_cloning(model, obs, actions, learning_rate=0.0)
    with pytest.raises(ValueError, match="actions"):
        behaviour_cloning(model, obs, actions[:5])
    with pytest.raises(ValueError, match=r"actions: expected shape"):
        behaviour_cloning(model, obs, actions.reshape(10, 24))
    with pytest.raises(TypeError, match="PlannerPolicy"):
        behaviour_cloning(types.SimpleNamespace(policy=th.nn.Linear(2, 2), seed=0), obs, actions)
    with pytest.warns(UserWarning, match="outside the action space"):
        behaviour_cloning(model, obs, actions * 10, epochs=1, progress_bar=False)


@pytest.mark.parametrize("noise", ["independent", "smooth"])
def test_behaviour_cloning_fits_log_std_in_closed_form(noise):
    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, range(200))
    model = _model(action_scale="box", log_std_init=0.0, noise=noise)
    history = behaviour_cloning(model, obs, actions, epochs=5, batch_size=64, progress_bar=False)
    policy = model.policy
    assert policy.noise_kind == noise
    obs_t, act_t = th.as_tensor(obs), th.as_tensor(actions)
    with th.no_grad():
        white = policy.whiten(policy.action_to_raw(act_t) - policy.raw_mean(obs_t))
        rms = white.pow(2).mean(dim=0).sqrt()
    np.testing.assert_allclose(policy.log_std.detach().numpy(), rms.log().numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(history["log_std"], rms.log().numpy(), rtol=1e-5, atol=1e-5)

    # the closed-form step is the maximum-likelihood one: it maximises the policy's exact likelihood of the targets
    def nll() -> float:
        with th.no_grad():
            return -policy.log_prob(obs_t, policy.action_to_raw(act_t)).mean().item()

    fitted = nll()
    with th.no_grad():
        policy.log_std.add_(0.1)
        up = nll()
        policy.log_std.sub_(0.2)
        down = nll()
    assert fitted < up and fitted < down
    # and it can be switched off (log_std then trained by gradient on the policy's own sft_loss)
    model = _model(action_scale="box", log_std_init=0.0, noise=noise)
    history = behaviour_cloning(model, obs, actions, epochs=1, progress_bar=False, fit_log_std=False)
    assert "log_std" not in history


class SmallSpreadEnv(ExpertInfoEnv):
    """The expert's last coordinate (a heading) spreads 300 times less than the others, as a plan's first headings do."""

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        info["human_plan"] = info["human_plan"] * np.array([1.0, 1.0, 1.0 / 300.0], np.float32)
        return obs, info


def test_regression_scales_fit_a_coordinate_with_a_small_spread():
    """Per-entry closed-form scales fit every entry relative to its own spread, better than one learned shared scale.

    At behaviour_cloning's defaults (learning rate 1e-3 decaying over the last 30 % of the steps), one torch thread,
    seeds 0-4, errors as a share of each entry's spread, measured while writing this test: positions 0.045-0.053
    with the closed-form scales against 0.069-0.078 with a learned shared scale in every seed; the small-spread
    entry 0.106-0.200 (mean 0.141) against 0.156-0.175 (mean 0.166). The small entry's fit is the noisier one
    (seed 0 gives 0.105 with two threads, 0.200 with one), so it is compared on the mean over seeds.
    """
    env = SmallSpreadEnv()
    obs, actions = collect_demonstrations(env, range(600))
    val_obs, val_actions = collect_demonstrations(env, range(1000, 1200))
    errors = {True: [], False: []}
    for seed in range(5):
        for fit in (True, False):
            model = _model(seed=seed, action_scale="box", noise="independent")
            behaviour_cloning(model, obs, actions, epochs=20, batch_size=64, progress_bar=False, fit_log_std=fit)
            with th.no_grad():
                plan = model.policy.sample(th.as_tensor(val_obs), deterministic=True)[1].numpy()
            errors[fit].append(np.abs(plan - val_actions).mean(axis=(0, 1)) / val_actions.std(axis=(0, 1)))
    closed, learned = np.array(errors[True]), np.array(errors[False])
    assert np.all(closed[:, :2] < 0.8 * learned[:, :2]), (closed, learned)
    assert closed[:, 2].mean() < 0.2 and closed[:, 2].mean() < 0.95 * learned[:, 2].mean(), (closed, learned)


def test_behaviour_cloning_bad_selection_arguments():
    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, range(16))
    val = (obs[:4], actions[:4])
    cases = [
        (dict(lr_schedule="linear"), r"lr_schedule must be one of \('cosine', 'constant', 'decay'\)"),
        (dict(monitor="val_pdms", validation=val), r"monitor must be one of \('val_l2', 'val_loss'\)"),
        (dict(early_stopping=0, validation=val), r"early_stopping must be None or a positive integer"),
        (dict(early_stopping=True, validation=val), r"early_stopping must be None or a positive integer"),
        (dict(early_stopping=2), r"early_stopping needs validation"),
        (dict(min_delta=-1.0, validation=val), r"min_delta must be a number >= 0"),
    ]
    for kwargs, match in cases:
        with pytest.raises(ValueError, match=match):
            behaviour_cloning(_model(), obs, actions, epochs=2, progress_bar=False, **kwargs)


def _val_l2(policy, val) -> float:
    with th.no_grad():
        plan = policy.sample(th.as_tensor(val[0]), deterministic=True)[1].numpy()
    return float(np.linalg.norm(plan - val[1], axis=-1).mean())


def test_best_held_out_epoch_is_kept_and_early_stopping():
    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, range(200))
    val = collect_demonstrations(env, range(1000, 1050))
    # a constant, too large learning rate: the held-out error wanders, so the best epoch is not the last one
    kwargs = dict(epochs=12, batch_size=16, learning_rate=5e-2, lr_schedule="constant", progress_bar=False, validation=val)
    kept = _model(seed=1, action_scale="box")
    history = behaviour_cloning(kept, obs, actions, **kwargs)
    best = int(np.argmin(history["val_l2"])) + 1
    assert history["best_epoch"] == best and history["epochs_run"] == 12
    assert _val_l2(kept.policy, val) == pytest.approx(min(history["val_l2"]), rel=1e-5)
    last = _model(seed=1, action_scale="box")
    history_last = behaviour_cloning(last, obs, actions, restore_best=False, **kwargs)
    assert history_last["val_l2"] == pytest.approx(history["val_l2"])
    assert _val_l2(last.policy, val) == pytest.approx(history["val_l2"][-1], rel=1e-5)
    # early stopping: stops `patience` epochs after the best one, and keeps the best weights
    stopped = _model(seed=1, action_scale="box")
    history_stop = behaviour_cloning(stopped, obs, actions, early_stopping=1, **kwargs)
    n = history_stop["epochs_run"]
    assert n == history_stop["best_epoch"] + 1 and n <= 12
    assert history_stop["val_l2"] == pytest.approx(history["val_l2"][:n])
    assert np.all(np.diff(history_stop["val_l2"][:-1]) < 0) and history_stop["val_l2"][-1] >= history_stop["val_l2"][-2]
    assert _val_l2(stopped.policy, val) == pytest.approx(min(history_stop["val_l2"]), rel=1e-5)


@pytest.mark.parametrize(
    ("kind", "at", "factor"),
    [("decay", 0.0, 1.0), ("decay", 0.7, 1.0), ("decay", 0.85, 0.5), ("decay", 1.0, 0.0), ("cosine", 0.5, 0.5),
     ("cosine", 1.0, 0.0), ("constant", 1.0, 1.0)],
)  # fmt: skip
def test_learning_rate_schedules(kind, at, factor):
    """The learning rate the SFT optimizer uses after a share ``at`` of the minibatch steps, read from the optimizer."""
    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, range(200))
    epochs, batch_size = 10, 20  # 10 minibatch steps per epoch, 100 in all
    seen = []
    original = th.optim.Adam.step

    def step(self, *args, **kwargs):
        seen.append(self.param_groups[0]["lr"])
        return original(self, *args, **kwargs)

    th.optim.Adam.step = step
    try:
        behaviour_cloning(
            _model(), obs, actions, epochs=epochs, batch_size=batch_size, learning_rate=1e-3, lr_schedule=kind,
            progress_bar=False,
        )  # fmt: skip
    finally:
        th.optim.Adam.step = original
    assert len(seen) == 100
    lrs = np.array([*seen, seen[-1] if kind == "constant" else 0.0]) / 1e-3  # the factor after the last step
    assert lrs[round(at * 100)] == pytest.approx(factor, abs=1e-6)
    assert np.all(np.diff(lrs) <= 1e-9)


def test_fit_noise_scale_is_the_maximum_likelihood_scale_and_checks_the_head():
    env = ExpertInfoEnv()
    obs, actions = collect_demonstrations(env, range(100))
    model = _model(action_scale="box", log_std_init=1.0, noise="smooth")
    values = fit_noise_scale(model.policy, obs, actions)
    policy = model.policy
    with th.no_grad():
        white = policy.whiten(policy.action_to_raw(th.as_tensor(actions)) - policy.raw_mean(th.as_tensor(obs)))
    np.testing.assert_allclose(values, white.pow(2).mean(dim=0).sqrt().log().reshape(-1).numpy(), rtol=1e-5, atol=1e-5)
    with pytest.raises(TypeError, match="fit_noise_scale needs a Gaussian head"):
        fit_noise_scale(types.SimpleNamespace(), obs, actions)
