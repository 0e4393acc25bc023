"""DrivingVecEnv: same results as DummyVecEnv of DrivingEnv, one scorer call per step, shared scenes,
SB3's seeding protocol, VecMonitor / VecNormalize."""

import copy

import gymnasium as gym
import numpy as np
import pytest
import rtw_drive
import rtw_drive.env as env_module
from gymnasium.utils.env_checker import check_env as gym_check_env
from rtw_drive.env import DrivingEnv
from rtw_drive.testing import add_agent, constant_accel_plan, constant_velocity_plan, intersection, straight_road
from rtw_drive.vec_env import DrivingVecEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecMonitor, VecNormalize


def make_scenes():
    out = []
    for i in range(3):
        s = straight_road(n_lanes=2, ego_speed=6.0 + 3 * i, scene_id=f"v/straight{i}")
        add_agent(s, "vehicle", x=45.0 + 10 * i, y=0.0, speed=2.0 * i)
        out.append(s)
    out.append(intersection("left", light="red", scene_id="v/red"))
    out.append(intersection("straight", light="green", scene_id="v/green"))
    return out


@pytest.fixture(scope="module")
def scenes():
    return make_scenes()


def random_plans(rng, n):
    speeds = rng.uniform(0.0, 15.0, n)
    accels = rng.uniform(-3.0, 2.0, n)
    yaws = rng.uniform(-0.2, 0.2, n)
    return np.stack([constant_accel_plan(v, a, w) for v, a, w in zip(speeds, accels, yaws, strict=True)]).astype(np.float32)


def test_is_sb3_vecenv(scenes):
    venv = DrivingVecEnv(4, scenes=scenes)
    assert isinstance(venv, VecEnv) and venv.num_envs == 4
    assert venv.observation_space == DrivingEnv(scenes=scenes).observation_space
    assert venv.action_space == DrivingEnv(scenes=scenes).action_space


def test_matches_dummy_vec_env(scenes):
    n = 6
    venv = DrivingVecEnv(n, scenes=scenes)
    dummy = DummyVecEnv([lambda: DrivingEnv(scenes=scenes) for _ in range(n)])
    rng = np.random.default_rng(0)
    venv.seed(3)
    dummy.seed(3)
    obs_v, obs_d = venv.reset(), dummy.reset()
    np.testing.assert_array_equal(obs_v, obs_d)
    for _ in range(4):
        plans = random_plans(rng, n)
        ov, rv, dv, iv = venv.step(plans)
        od, rd, dd, id_ = dummy.step(plans)
        np.testing.assert_array_equal(ov, od)  # auto-reset to the same next scenes
        np.testing.assert_allclose(rv, rd, atol=1e-6)
        np.testing.assert_array_equal(dv, dd)
        assert dv.all()
        for a, b in zip(iv, id_, strict=True):
            assert a["scene_id"] == b["scene_id"] and a["seed"] == b["seed"]
            np.testing.assert_array_equal(a["human_plan"], b["human_plan"])
            np.testing.assert_array_equal(a["terminal_observation"], b["terminal_observation"])
            assert a["metrics"].keys() == b["metrics"].keys()
            for k in a["metrics"]:
                assert a["metrics"][k] == pytest.approx(b["metrics"][k], abs=1e-6), k
        for a, b in zip(venv.reset_infos, dummy.reset_infos, strict=True):
            assert a["scene_id"] == b["scene_id"]


def test_one_batched_scorer_call_and_shared_scenes(scenes, monkeypatch):
    import rtw_drive.scoring as scoring

    calls = []
    real = scoring.score_flat

    def counting(scene_list, plans, scene_index, **kw):
        calls.append((len(scene_list), len(plans)))
        return real(scene_list, plans, scene_index, **kw)

    monkeypatch.setattr(scoring, "score_flat", counting)
    venv = DrivingVecEnv(8, scenes=scenes)
    venv._seeds = [1] * 4 + [3] * 4  # two GRPO groups of 4
    venv.reset()
    assert len({id(e.scene) for e in venv.envs}) == 2
    assert all(e.scene is venv.envs[0].scene for e in venv.envs[:4])
    _, _rewards, _, infos = venv.step(random_plans(np.random.default_rng(1), 8))
    assert calls == [(2, 8)]  # one call, each scene once
    assert {i["scene_id"] for i in infos[:4]} == {scenes[1].scene_id}


def test_suite_scenes_built_once(monkeypatch):
    made = []
    gen = env_module._generator()
    real = gen.make_scenes

    def counting(suite, seeds):
        made.append(list(seeds))
        return real(suite, seeds)

    monkeypatch.setattr(gen, "make_scenes", counting)
    monkeypatch.setattr(env_module, "_STORES", {})
    venv = DrivingVecEnv(8, suite="navtest")
    seeds = venv.get_attr("query_seeds")[0][:2]
    venv._seeds = [int(seeds[0])] * 4 + [int(seeds[1])] * 4
    venv.reset()
    assert made == [sorted(int(s) for s in seeds)]  # one generator call, each scene once
    other = DrivingVecEnv(2, suite="navtest")  # a second env of the suite shares the store
    other._seeds = [int(seeds[0])] * 2
    other.reset()
    assert other.envs[0].scene is venv.envs[0].scene and len(made) == 1
    more = [int(s) for s in venv.query_seeds[:5]]
    venv.prefetch(more)  # the 3 missing scenes in one call, with their observations
    assert made[1] == sorted(more[2:]) and len(made) == 2
    assert len(venv.store._obs["vector"]._cache) == 5


def test_seeding_protocol(scenes):
    venv = DrivingVecEnv(3, scenes=scenes)
    assert venv.seed(5) == [5, 6, 7]
    venv.reset()
    assert [i["seed"] for i in venv.reset_infos] == [DrivingEnv(scenes=scenes).reset(seed=s)[1]["seed"] for s in (5, 6, 7)]
    assert venv._seeds == [None, None, None]  # consumed
    venv._seeds = [0, 4, 2]  # set directly, as GRPO does
    venv.reset()
    assert [i["seed"] for i in venv.reset_infos] == [0, 4, 2]
    assert venv._seeds == [None] * 3
    venv.set_options({"scene_seed": 3})
    venv.reset()
    assert [i["seed"] for i in venv.reset_infos] == [3, 3, 3]
    assert venv._options == [{}] * 3
    # a re-seeded vec env reproduces its episode sequence, auto-resets included
    seqs = []
    for _ in range(2):
        venv.seed(11)
        venv.reset()
        seq = []
        for _ in range(3):
            _, _, _, infos = venv.step(np.zeros((3, 8, 3), dtype=np.float32))
            seq.append([i["seed"] for i in infos])
        seqs.append(seq)
    assert seqs[0] == seqs[1]


def test_attrs_and_methods(scenes):
    venv = DrivingVecEnv(3, scenes=scenes)
    seeds = venv.get_attr("query_seeds")
    assert len(seeds) == 3 and all(np.array_equal(s, np.arange(len(scenes))) for s in seeds)
    np.testing.assert_array_equal(venv.query_seeds, seeds[0])
    venv.env_method("set_reward", "epdms", indices=[1])
    venv.set_attr("reward", "ep", indices=2)
    assert venv.get_attr("reward") == ["pdms", "epdms", "ep"]
    venv._seeds = [0, 0, 0]
    venv.reset()
    _, rewards, _, infos = venv.step(np.stack([constant_velocity_plan(5.0)] * 3).astype(np.float32))
    for r, key, info in zip(rewards, ("pdms", "epdms", "ep"), infos, strict=True):
        assert r == pytest.approx(info["metrics"][key], abs=1e-6)
    assert venv.env_is_wrapped(VecMonitor) == [False] * 3
    with pytest.raises(ValueError):
        venv.set_attr("reward", "nope")


def test_bad_actions(scenes):
    venv = DrivingVecEnv(2, scenes=scenes)
    venv.reset()
    with pytest.raises(ValueError, match=r"\(2, 8, 3\)"):
        venv.step(np.zeros((3, 8, 3)))
    bad = np.zeros((2, 8, 3))
    bad[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        venv.step(bad)
    zero = DrivingVecEnv(2, scenes=scenes, on_invalid="zero")
    zero.reset()
    _, rewards, _, infos = zero.step(bad)
    assert rewards[1] == 0.0 and infos[1]["metrics"]["invalid"] == 1.0 and infos[0]["metrics"]["invalid"] == 0.0
    with pytest.raises(ValueError, match="num_envs"):
        DrivingVecEnv(0, scenes=scenes)


def test_vec_monitor_and_normalize(scenes):
    venv = VecNormalize(VecMonitor(DrivingVecEnv(4, scenes=scenes)), norm_obs=True, norm_reward=True)
    obs = venv.reset()
    assert obs.shape == (4, rtw_drive.observation.OBS_DIM)
    rng = np.random.default_rng(2)
    for _ in range(3):
        obs, _rewards, dones, infos = venv.step(random_plans(rng, 4))
        assert dones.all() and all("episode" in i and i["episode"]["l"] == 1 for i in infos)
        raw = [i["metrics"]["pdms"] for i in infos]
        np.testing.assert_allclose([i["episode"]["r"] for i in infos], raw, atol=1e-5)
    assert venv.obs_rms.count > 4
    # get_attr passes through the wrappers
    assert len(venv.get_attr("query_seeds")) == 4


def test_deepcopy_and_render(scenes):
    venv = DrivingVecEnv(2, scenes=scenes, render_mode="rgb_array")
    venv.reset()
    clone = copy.deepcopy(venv)
    assert clone.store is venv.store and clone.envs[0].scene is venv.envs[0].scene
    images = venv.get_images()
    assert len(images) == 2 and images[0].ndim == 3 and images[0].shape[2] == 3


class _StageWrapper(gym.Wrapper):
    """A minimal stage-reward wrapper: reward = metrics[stage]."""

    def __init__(self, env, stage="pdms"):
        super().__init__(env)
        self.stage = stage

    def set_stage(self, name):
        self.stage = name

    def step(self, action):
        obs, _reward, terminated, truncated, info = self.env.step(action)
        return obs, info["metrics"][self.stage], terminated, truncated, info


def test_wrapper_class_set_stage(scenes, monkeypatch):
    import rtw_drive.scoring as scoring

    calls = []
    real = scoring.score_flat
    monkeypatch.setattr(scoring, "score_flat", lambda *a, **k: calls.append(1) or real(*a, **k))
    venv = VecMonitor(DrivingVecEnv(4, scenes=scenes, wrapper_class=_StageWrapper))
    dummy = DummyVecEnv([lambda: _StageWrapper(DrivingEnv(scenes=scenes)) for _ in range(4)])
    venv.env_method("set_stage", "ep", indices=[1, 2])
    dummy.env_method("set_stage", "ep", indices=[1, 2])
    assert venv.get_attr("stage") == ["pdms", "ep", "ep", "pdms"]
    assert venv.env_is_wrapped(_StageWrapper) == [True] * 4
    rng = np.random.default_rng(5)
    venv.seed(1)
    dummy.seed(1)
    np.testing.assert_array_equal(venv.reset(), dummy.reset())
    for _ in range(2):
        calls.clear()
        plans = random_plans(rng, 4)
        ov, rv, _, iv = venv.step(plans)
        assert len(calls) == 1  # still one batched scorer call
        od, rd, _, id_ = dummy.step(plans)
        np.testing.assert_array_equal(ov, od)
        np.testing.assert_allclose(rv, rd, atol=1e-6)
        np.testing.assert_allclose(rv[1], iv[1]["metrics"]["ep"], atol=1e-6)
        np.testing.assert_array_equal(iv[0]["terminal_observation"], id_[0]["terminal_observation"])


def test_commonroad_scenes_run_in_the_envs():
    """Real CommonRoad queries (issue 6) run in DrivingEnv, DrivingVecEnv and evaluate."""
    import os

    from conftest import SHARED_DATA

    path = os.path.join(SHARED_DATA, "commonroad", "USA_US101-4_1_T-1.xml")
    if not os.path.exists(path):
        pytest.skip(f"CommonRoad data not found at {path}")
    from rtw_drive.scenes.commonroad import load_commonroad

    scenes = load_commonroad(path, max_queries_per_file=6)
    env = DrivingEnv(scenes=scenes)
    gym_check_env(env)
    venv = DrivingVecEnv(4, scenes=scenes, obs="dict")
    venv._seeds = [int(s) for s in env.query_seeds[:2]] * 2
    obs = venv.reset()
    assert obs["vector"].shape == (4, rtw_drive.observation.OBS_DIM) and np.isfinite(obs["vector"]).all()
    _, rewards, _, infos = venv.step(np.stack([i["human_plan"] for i in venv.reset_infos]))
    assert np.all((rewards >= 0) & (rewards <= 1)) and all(set(rtw_drive.METRIC_KEYS) <= set(i["metrics"]) for i in infos)
    result = rtw_drive.evaluate(None, scenes=scenes)
    assert result.n_scenes == len(scenes)


def test_prefetch_rejects_unknown_seeds(scenes):
    venv = DrivingVecEnv(2, scenes=scenes)
    venv.prefetch()
    assert len(venv.store._obs["vector"]._cache) == len(scenes)
    with pytest.raises(ValueError, match="not query seeds"):
        venv.prefetch([0, 1000])


@pytest.mark.parametrize("obs", ["vector", "dict"])
def test_batched_resets_match_dummy_vec_env_and_hand_out_independent_arrays(scenes, obs):
    """The sub-envs are reset together (observations and infos built once per reset): every observation, info,
    reset info and sub-env generator state is DummyVecEnv's, and the arrays handed out are the caller's own."""
    n = 5
    venv = DrivingVecEnv(n, scenes=scenes, obs=obs)
    dummy = DummyVecEnv([lambda: DrivingEnv(scenes=scenes, obs=obs) for _ in range(n)])
    rng = np.random.default_rng(4)

    def rows(batch):
        return {k: v.copy() for k, v in batch.items()} if isinstance(batch, dict) else batch.copy()

    def assert_obs_equal(a, b):
        for key in a if isinstance(a, dict) else [None]:
            np.testing.assert_array_equal(a if key is None else a[key], b if key is None else b[key])

    venv._seeds, dummy._seeds = [1, 1, 3, 1000, 0], [1, 1, 3, 1000, 0]  # 1000: not a query seed, a drawn scene
    venv.set_options({"scene_seed": 2}), dummy.set_options({"scene_seed": 2})
    venv._options[1] = dummy._options[1] = {}
    venv._options[4] = dummy._options[4] = {}
    ov, od = venv.reset(), dummy.reset()
    assert_obs_equal(ov, od)
    for step in range(3):
        for a, b in zip(venv.reset_infos, dummy.reset_infos, strict=True):
            assert a.keys() == b.keys() and a["scene_id"] == b["scene_id"] and a["seed"] == b["seed"]
            np.testing.assert_array_equal(a["human_plan"], b["human_plan"])
        before = rows(ov)
        plans = random_plans(rng, n)
        new_v, rv, _, iv = venv.step(plans)
        new_d, rd, _, id_ = dummy.step(plans)
        assert_obs_equal(new_v, new_d)
        np.testing.assert_allclose(rv, rd, atol=1e-6)
        for a, b in zip(iv, id_, strict=True):
            assert list(a) == list(b)  # the same keys in the same order
            assert a["scene_id"] == b["scene_id"] and a["seed"] == b["seed"] and a["metrics"].keys() == b["metrics"].keys()
            np.testing.assert_array_equal(a["human_plan"], b["human_plan"])
            assert_obs_equal(a["terminal_observation"], b["terminal_observation"])
        for i in range(n):
            assert_obs_equal(
                iv[i]["terminal_observation"], {k: v[i] for k, v in before.items()} if obs == "dict" else before[i]
            )
        # the returned batch, the terminal observations and the human plans are independent of each other
        for batch in (new_v, *(i["terminal_observation"] for i in iv)):
            for value in batch.values() if isinstance(batch, dict) else [batch]:
                value[...] = 77
        iv[0]["human_plan"][...] = -7
        assert not np.all(iv[1]["human_plan"] == -7) and not np.all(venv.reset_infos[0]["human_plan"] == -7)
        assert [e.np_random.bit_generator.state for e in venv.envs] == [e.np_random.bit_generator.state for e in dummy.envs]
        assert [e.scene_seed for e in venv.envs] == [e.scene_seed for e in dummy.envs]
        assert all(e.last_plan is None and e.last_metrics is None for e in venv.envs)  # cleared by the auto-reset
        ov = venv.reset() if step == 1 else rows(new_d)  # the private batch was not touched by the writes above
        if step == 1:
            assert_obs_equal(ov, dummy.reset())
        else:
            assert_obs_equal(venv._returned(), new_d)
