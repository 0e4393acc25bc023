"""Tests of the Run-then-Walk stage schedule (sb3_rtw.stages, sb3_rtw.schedule) on GRPO with a tiny one-step scoring env."""

from __future__ import annotations

import csv
import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger, configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_rtw.grpo import GRPO
from sb3_rtw.rewards import METRIC_KEYS, run_planning_reward, walk_planning_reward
from sb3_rtw.schedule import StageScheduleCallback
from sb3_rtw.stages import Plateau, Stage, StageLRSchedule, schedule_timesteps
from sb3_rtw.wrappers import StageRewardWrapper, VecStageRewardWrapper, find_vec_stage_wrapper

N_SEEDS = 16  # one epoch = 16 queries = 4 updates of batch_size 4
GROUP, BATCH = 4, 4
ROLLOUT = GROUP * BATCH  # env steps per update
EPOCH = N_SEEDS * GROUP  # env steps per epoch


class EndpointEnv(gym.Env):
    """One-step scoring env: observe a target, act an endpoint, get the metrics contract in info."""

    query_seeds = list(range(N_SEEDS))

    def __init__(self, unsafe: bool = False) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.unsafe = unsafe
        self.count = 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.target = self.np_random.uniform(-0.5, 0.5, 2).astype(np.float32)
        return self.target.copy(), {}

    def step(self, action):
        action = np.clip(action, -1.0, 1.0)
        self.count += 1
        metrics = {key: 1.0 for key in METRIC_KEYS}
        metrics["dac"] = 0.0 if self.unsafe else float(np.abs(action).max() < 0.9)
        metrics["nc"] = float(action[0] > -0.8)
        metrics["ep"] = float(np.clip((action[0] + 1.0) / 2.0, 0.0, 1.0))
        metrics["endpoint_l1"] = float(np.abs(action - self.target).sum() * 40.0)
        metrics["pdms"] = metrics["nc"] * metrics["dac"] * (5.0 * metrics["ep"] + 7.0) / 12.0
        metrics["counter"] = float(self.count)  # an extra, ever-increasing key (beyond the contract)
        return self.target.copy(), -5.0, True, False, {"metrics": metrics}


def make_model(env=None, **kwargs) -> GRPO:
    env = env if env is not None else DummyVecEnv([EndpointEnv for _ in range(4)])
    kwargs = {"group_size": GROUP, "batch_size": BATCH, "policy_kwargs": {"net_arch": [16]}, "seed": 0, **kwargs}
    return GRPO("RunWalkPolicy", env, **kwargs)


def params(policy: th.nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().copy() for k, v in policy.state_dict().items()}


def same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def run_walk(run: dict, walk: dict, **walk_reward_kwargs) -> list[Stage]:
    return [Stage("run", "run", **run), Stage("walk", "walk", reward_kwargs=walk_reward_kwargs or None, **walk)]


def test_switch_at_timestep_and_walk_anchored_to_run_checkpoint(tmp_path):
    model = make_model()
    sft = params(model.policy)  # the starting checkpoint (stands for SFT)
    assert same(params(model.ref_policy), sft)
    callback = StageScheduleCallback(run_walk({"timesteps": 3 * ROLLOUT}, {"timesteps": 2 * ROLLOUT}), save_dir=tmp_path)
    model.learn(100_000, callback=callback)

    assert callback.transitions == [("run", 0), ("walk", 3 * ROLLOUT)]
    assert callback.finished and callback.current_stage.name == "walk"
    assert (tmp_path / "run_end.zip").is_file() and (tmp_path / "walk_end.zip").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_end.zip", "walk_end.zip"]  # no temporary left
    run_ckpt = GRPO.load(tmp_path / "run_end.zip")
    assert run_ckpt.num_timesteps == 3 * ROLLOUT
    # Run's rollouts were scored with PDMS, not with the env's own reward (-5)
    np.testing.assert_allclose(run_ckpt.last_group_rewards, run_planning_reward(run_ckpt.last_group_metrics), rtol=1e-6)
    # Walk's KL reference is the Run checkpoint's policy, not SFT's
    assert same(params(model.ref_policy), params(run_ckpt.policy))
    assert not same(params(model.ref_policy), sft)
    assert same(params(run_ckpt.ref_policy), sft)  # during Run the reference was SFT
    walk_ckpt = GRPO.load(tmp_path / "walk_end.zip")
    assert same(params(walk_ckpt.policy), params(model.policy))
    assert walk_ckpt.schedule_state["done"] and not run_ckpt.schedule_state["done"]
    # the callback wrapped the env itself, and the last rollout was scored with the Walk reward
    assert isinstance(model.env, VecStageRewardWrapper) and model.env.stage == "walk"
    np.testing.assert_allclose(model.last_group_rewards, walk_planning_reward(model.last_group_metrics), rtol=1e-6)
    assert model.last_group_rewards.shape == (BATCH, GROUP)
    # a finished schedule is started over by a new callback, which says so
    again = StageScheduleCallback(run_walk({"timesteps": ROLLOUT}, {"timesteps": ROLLOUT}))
    with pytest.warns(UserWarning) as record:
        model.learn(100_000, callback=again, reset_num_timesteps=False)
    messages = [str(w.message) for w in record]
    assert any("a finished schedule" in m for m in messages)
    assert any("differs from the starting policy" in m for m in messages)  # its reference is still the Run anchor
    start = 5 * ROLLOUT  # the rollout the first schedule cut short (at its first step) is not counted
    assert again.transitions == [("run", start), ("walk", start + ROLLOUT)]


def test_stage_learning_rate_schedule_and_beta():
    class Record(StageScheduleCallback):
        records: list

        def _on_rollout_end(self) -> None:
            super()._on_rollout_end()
            self.records.append((self.current_stage.name, self.model.beta, self.model.lr_schedule(1.0)))

    stages = [
        Stage("run", "run", timesteps=2 * ROLLOUT, learning_rate=1e-3, beta=0.0),
        Stage("walk", "walk", timesteps=4 * ROLLOUT, learning_rate=5e-4, lr_schedule="cosine", beta=0.1),
    ]
    model = make_model(learning_rate=3e-4, beta=0.04)
    callback = Record(stages)
    callback.records = []
    model.learn(100_000, callback=callback)
    run = [r for r in callback.records if r[0] == "run"]
    walk = [r for r in callback.records if r[0] == "walk"]
    assert len(run) == 2 and len(walk) == 4
    assert all(beta == 0.0 and lr == pytest.approx(1e-3) for _, beta, lr in run)
    assert all(beta == 0.1 for _, beta, _ in walk)
    walk_lrs = [lr for _, _, lr in walk]
    expected = [5e-4 * 0.5 * (1 + np.cos(np.pi * k / 4)) for k in range(4)]
    np.testing.assert_allclose(walk_lrs, expected, rtol=1e-9)
    assert isinstance(model.lr_schedule, StageLRSchedule)
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(walk_lrs[-1])
    # a stage without its own values falls back to the model's
    model2 = make_model(learning_rate=3e-4, beta=0.04)
    model2.learn(
        100_000,
        callback=StageScheduleCallback(
            [Stage("run", "run", timesteps=ROLLOUT, beta=0.2), Stage("w", "walk", timesteps=ROLLOUT)]
        ),
    )
    assert model2.beta == 0.04 and model2.policy.optimizer.param_groups[0]["lr"] == pytest.approx(3e-4)


def _hand_wrapped():
    # the user's own Walk reward for the stage name "walk" (a tighter endpoint step) must be kept
    return StageRewardWrapper(EndpointEnv(), {"run": "run", "walk": functools.partial(walk_planning_reward, delta=2.0)})


def _run_only_wrapped():
    return StageRewardWrapper(EndpointEnv(), {"run": "run"})


@pytest.mark.parametrize("factory", [_hand_wrapped, _run_only_wrapped, EndpointEnv])
def test_every_subproc_sub_env_switches_reward(factory):
    env = SubprocVecEnv([factory for _ in range(4)], start_method="fork")
    try:
        model = make_model(env)
        callback = StageScheduleCallback(run_walk({"timesteps": 2 * ROLLOUT}, {"timesteps": 2 * ROLLOUT}))
        model.learn(100_000, callback=callback)
        if factory is EndpointEnv:  # not wrapped by hand: the callback wrapped the whole VecEnv
            assert isinstance(model.env, VecStageRewardWrapper) and model.env.venv is env and model.env.stage == "walk"
        else:  # wrapped by hand: not wrapped again, every sub-env switched in its own process
            assert find_vec_stage_wrapper(model.env) is None
            assert env.get_attr("stage") == ["walk"] * 4
            assert all(set(names) == {"run", "walk"} for names in env.get_attr("stage_names"))
        delta = 2.0 if factory is _hand_wrapped else 10.0
        expected = walk_planning_reward(model.last_group_metrics, delta=delta)
        np.testing.assert_allclose(model.last_group_rewards, expected, rtol=1e-6)
        assert not np.allclose(model.last_group_rewards, run_planning_reward(model.last_group_metrics))
    finally:
        env.close()


def test_dummy_vec_env_sub_envs_wrapped_by_hand():
    env = DummyVecEnv([_run_only_wrapped for _ in range(4)])
    model = make_model(env)
    model.learn(100_000, callback=StageScheduleCallback(run_walk({"timesteps": ROLLOUT}, {"timesteps": ROLLOUT})))
    assert [e.stage for e in env.envs] == ["walk"] * 4
    np.testing.assert_allclose(model.last_group_rewards, walk_planning_reward(model.last_group_metrics), rtol=1e-6)


@pytest.mark.parametrize("reset_num_timesteps", [False, True])
def test_resume_mid_walk_keeps_walk_and_run_anchor(tmp_path, monkeypatch, reset_num_timesteps):
    stages = run_walk({"timesteps": 2 * ROLLOUT}, {"timesteps": 4 * ROLLOUT})
    model = make_model()
    model.learn(4 * ROLLOUT, callback=StageScheduleCallback(stages, save_dir=tmp_path))  # stops mid-Walk
    assert model.schedule_state["index"] == 1 and not model.schedule_state["done"]
    model.save(tmp_path / "mid_walk.zip")
    run_policy = params(GRPO.load(tmp_path / "run_end.zip").policy)

    resumed = GRPO.load(tmp_path / "mid_walk.zip", env=DummyVecEnv([EndpointEnv for _ in range(4)]))
    assert same(params(resumed.ref_policy), run_policy)
    calls = []
    original = GRPO.reanchor_reference

    def spy(self):
        calls.append(self.num_timesteps)
        original(self)

    monkeypatch.setattr(GRPO, "reanchor_reference", spy)
    callback = StageScheduleCallback(stages, save_dir=tmp_path)
    resumed.learn(100_000, callback=callback, reset_num_timesteps=reset_num_timesteps)
    assert calls == []  # no re-anchoring: the reference is still the Run anchor
    assert callback.transitions == [("run", 0), ("walk", 2 * ROLLOUT)]
    assert callback.finished and callback.current_stage.name == "walk"
    assert same(params(resumed.ref_policy), run_policy)
    assert resumed.env.stage == "walk"
    np.testing.assert_allclose(resumed.last_group_rewards, walk_planning_reward(resumed.last_group_metrics), rtol=1e-6)
    # the resumed Walk ran its remaining 2 updates, not 4 again (2 Run + 2 Walk before the save)
    assert resumed._n_updates == 2 + 4


def test_resume_from_run_end_switches_to_walk_and_reanchors(tmp_path):
    stages = run_walk({"timesteps": 2 * ROLLOUT}, {"timesteps": 2 * ROLLOUT})
    make_model().learn(2 * ROLLOUT, callback=StageScheduleCallback(stages, save_dir=tmp_path))
    loaded = GRPO.load(tmp_path / "run_end.zip", env=DummyVecEnv([EndpointEnv for _ in range(4)]))
    run_policy = params(loaded.policy)
    assert not same(params(loaded.ref_policy), run_policy)
    callback = StageScheduleCallback(stages)
    loaded.learn(100_000, callback=callback, reset_num_timesteps=False)
    assert callback.transitions == [("run", 0), ("walk", 2 * ROLLOUT)]
    assert same(params(loaded.ref_policy), run_policy)


def test_epoch_stages_follow_epoch_progress(tmp_path):
    model = make_model()
    callback = StageScheduleCallback(run_walk({"epochs": 1}, {"epochs": 0.5}))
    model.learn(100_000, callback=callback)
    assert callback.transitions == [("run", 0), ("walk", EPOCH)]
    assert callback.finished
    # schedule_timesteps gives the exact budget: training ends with the last stage, whose checkpoint is saved
    stages = run_walk({"epochs": 1}, {"epochs": 0.3})  # 0.3 epochs = 1.2 updates of 4 of the 16 seeds: 2 updates
    total = schedule_timesteps(stages, n_query_seeds=N_SEEDS, group_size=GROUP, batch_size=BATCH)
    assert total == (4 + 2) * ROLLOUT
    model = make_model()
    callback = StageScheduleCallback(stages, save_dir=tmp_path)
    model.learn(total, callback=callback)
    assert model.num_timesteps == total and callback.finished
    assert (tmp_path / "walk_end.zip").is_file() and model._n_updates == 6
    assert schedule_timesteps(stages, N_SEEDS, GROUP, BATCH, switch=Plateau(max_epochs=1)) == total
    assert schedule_timesteps([Stage("a", "run", timesteps=17)], N_SEEDS, GROUP, BATCH) == 2 * ROLLOUT


def test_plateau_switches_after_patience():
    # "ttc" is constant: the first epoch sets the best, the second does not improve it
    model = make_model()
    callback = StageScheduleCallback(
        run_walk({"epochs": 10}, {"timesteps": ROLLOUT}), switch=Plateau(metric="rollout/ttc", patience=1, min_epochs=2)
    )
    model.learn(100_000, callback=callback)
    assert callback.transitions == [("run", 0), ("walk", 2 * EPOCH)]
    assert model.schedule_state["plateau"]["epoch_means"] == []  # reset for the Walk stage (the last one)


def test_plateau_bounded_by_max_epochs_and_min_epochs():
    # "counter" increases every step: it always improves, so only max_epochs ends the stage
    model = make_model()
    plateau = Plateau(metric="rollout/counter", patience=1, min_epochs=1, max_epochs=3)
    callback = StageScheduleCallback(run_walk({"epochs": 10}, {"timesteps": ROLLOUT}), switch=plateau)
    model.learn(100_000, callback=callback)
    assert callback.transitions == [("run", 0), ("walk", 3 * EPOCH)]
    # min_epochs holds a plateaued metric back
    model = make_model()
    plateau = Plateau(metric="rollout/ttc", patience=1, min_epochs=3)
    callback = StageScheduleCallback(run_walk({"epochs": 10}, {"timesteps": ROLLOUT}), switch=plateau)
    model.learn(100_000, callback=callback)
    assert callback.transitions == [("run", 0), ("walk", 3 * EPOCH)]


def test_plateau_unknown_metric():
    callback = StageScheduleCallback(run_walk({"epochs": 2}, {"epochs": 1}), switch=Plateau(metric="rollout/speed"))
    with pytest.raises(KeyError, match=r"no key 'speed'.*pdms"):
        make_model().learn(100_000, callback=callback)


def test_logs_stage_safe_support_and_transition_text(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = make_model()
    model.set_logger(configure(str(tmp_path), ["csv", "tensorboard"]))
    callback = StageScheduleCallback(run_walk({"timesteps": 2 * ROLLOUT}, {"timesteps": 2 * ROLLOUT}))
    model.learn(100_000, callback=callback)
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(float(r["schedule/stage"])) for r in rows] == [0, 0, 1, 1]
    supports = [float(r["schedule/safe_support"]) for r in rows]
    assert all(0.0 <= s <= 1.0 for s in supports)
    metrics = model.last_group_metrics
    passed = ((metrics["nc"] > 0) & (metrics["dac"] > 0)).any(axis=1).mean()
    assert supports[-1] == pytest.approx(passed) == pytest.approx(callback.safe_support)
    events = EventAccumulator(str(tmp_path), size_guidance={"tensors": 0}).Reload()
    texts = [
        e.tensor_proto.string_val[0].decode()
        for tag in events.Tags()["tensors"]
        if tag.startswith("schedule/transition")
        for e in events.Tensors(tag)
    ]
    assert any("'run' -> 'walk'" in text and "re-anchored" in text for text in texts), texts


def test_warns_when_safe_support_low_at_walk_switch():
    env = DummyVecEnv([functools.partial(EndpointEnv, unsafe=True) for _ in range(4)])
    callback = StageScheduleCallback(run_walk({"timesteps": ROLLOUT}, {"timesteps": ROLLOUT}), min_safe_support=0.5)
    with pytest.warns(UserWarning, match=r"safe_support is 0\.00 at the switch into the Walk stage 'walk'"):
        make_model(env).learn(100_000, callback=callback)
    # the first stage being Walk: checked after its first rollout
    env = DummyVecEnv([functools.partial(EndpointEnv, unsafe=True) for _ in range(4)])
    with pytest.warns(UserWarning, match="safe_support"):
        make_model(env).learn(100_000, callback=StageScheduleCallback([Stage("walk", "walk", timesteps=ROLLOUT)]))


def test_first_stage_reference_is_the_starting_checkpoint():
    model = make_model()
    with th.no_grad():  # stands for SFT without re-anchoring: the reference still holds the initial weights
        for p in model.policy.parameters():
            p.add_(0.1)
    start = params(model.policy)
    with pytest.warns(UserWarning, match="differs from the starting policy"):
        model.learn(100_000, callback=StageScheduleCallback([Stage("run", "run", timesteps=ROLLOUT)]))
    assert not same(params(model.ref_policy), start)
    model = make_model()
    with th.no_grad():
        for p in model.policy.parameters():
            p.add_(0.1)
    start = params(model.policy)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.learn(100_000, callback=StageScheduleCallback([Stage("run", "run", timesteps=ROLLOUT)], reanchor_first=True))
    assert same(params(model.ref_policy), start)


def test_non_grpo_model_type_error():
    env = DummyVecEnv([EndpointEnv])
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=16, policy_kwargs={"net_arch": [8]})
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default logger would create a tempdir/SB3-* folder
    with pytest.raises(TypeError, match=r"drives a sb3_rtw\.GRPO model.*got a PPO"):
        model.learn(32, callback=StageScheduleCallback(run_walk({"timesteps": 16}, {"timesteps": 16})))


def test_bad_input():
    with pytest.raises(ValueError, match="needs a length"):
        Stage("run", "run")
    with pytest.raises(ValueError, match="lr_schedule"):
        Stage("run", "run", epochs=1, lr_schedule="linear")
    with pytest.raises(ValueError, match="beta"):
        Stage("run", "run", epochs=1, beta=-0.1)
    with pytest.raises(ValueError, match="epochs"):
        Stage("run", "run", epochs=0)
    with pytest.raises(ValueError, match="timesteps"):
        Stage("run", "run", timesteps=1.5)
    with pytest.raises(ValueError, match=r"unknown reward 'sprint'; known rewards: .*run.*walk"):
        Stage("run", "sprint", epochs=1)
    with pytest.raises(ValueError, match="file name"):
        Stage("a/b", "run", epochs=1)
    with pytest.raises(ValueError, match="patience"):
        Plateau(patience=0)
    with pytest.raises(ValueError, match="rollout/"):
        Plateau(metric="ep")
    with pytest.raises(ValueError, match="max_epochs"):
        Plateau(min_epochs=3, max_epochs=2)
    with pytest.raises(ValueError, match="non-empty list"):
        StageScheduleCallback([])
    with pytest.raises(ValueError, match="unique"):
        StageScheduleCallback([Stage("a", "run", epochs=1), Stage("a", "walk", epochs=1)])
    with pytest.raises(ValueError, match="switch"):
        StageScheduleCallback([Stage("a", "run", epochs=1)], switch="plateau")

    # epochs need an env with query_seeds
    class NoSeeds(EndpointEnv):
        query_seeds = None

    model = make_model(DummyVecEnv([NoSeeds for _ in range(4)]))
    with pytest.raises(ValueError, match="query_seeds"):
        model.learn(100, callback=StageScheduleCallback([Stage("run", "run", epochs=1)]))
    # some sub-envs wrapped by hand, others not
    model = make_model(DummyVecEnv([_run_only_wrapped, EndpointEnv]))
    with pytest.raises(ValueError, match="only some sub-envs"):
        model.learn(100, callback=StageScheduleCallback([Stage("run", "run", timesteps=16)]))
