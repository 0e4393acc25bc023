"""rtw_drive.distributed: RayScorer on a local Ray (2 CPUs) returns what the local scorer returns, bit for bit."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

ray = pytest.importorskip("ray")

import rtw_drive  # noqa: E402
from rtw_drive.distributed import RayScorer, ScorerActorError, scene_owner  # noqa: E402
from rtw_drive.scoring import score, score_flat  # noqa: E402
from rtw_drive.testing import add_agent, constant_velocity_plan, intersection, straight_road  # noqa: E402
from rtw_drive.vec_env import DrivingVecEnv  # noqa: E402

# Tests share two CPUs; half a CPU per actor lets a second scorer start beside the module's.
ACTOR_CPUS = 0.5


@pytest.fixture(scope="module")
def local_ray():
    started = not ray.is_initialized()
    if started:
        ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=200 * 2**20, log_to_driver=False)
    yield
    if started:
        ray.shutdown()


@pytest.fixture(scope="module")
def scorer(local_ray):
    with RayScorer(2, num_cpus=ACTOR_CPUS) as s:
        yield s


@pytest.fixture(scope="module")
def scenes():
    """Scenes of every suite, and two hand-made scenes that share a scene_id (different content)."""
    out = []
    for suite in ("train", "navtest", "navhard"):
        out += rtw_drive.make_scenes(suite, rtw_drive.suite_seeds(suite)[:2])
    out += [straight_road(), straight_road(n_lanes=3, ego_speed=12.0), intersection()]
    assert out[-3].scene_id == out[-2].scene_id
    return out


def _plans(scenes, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    index = rng.integers(0, len(scenes), n)
    noise = rng.normal(0.0, 1.0, (n, 8, 3)) * np.array([1.5, 0.8, 0.05])
    return np.stack([scenes[i].human_plan for i in index]) + noise, index


def _assert_same(got: dict, expected: dict) -> None:
    assert list(got) == list(expected)
    for key, value in expected.items():
        assert got[key].dtype == value.dtype and got[key].shape == value.shape, key
        assert np.array_equal(got[key], value, equal_nan=True), key


def test_scene_owner_is_stable_and_spread() -> None:
    ids = [f"navtest/{i:06d}" for i in range(1024)]
    owners = [scene_owner(i, 4) for i in ids]
    counts = np.bincount(owners, minlength=4)
    assert counts.min() > 0.2 * len(ids)
    # the same owners in a process with another string-hash seed
    code = f"from rtw_drive.distributed import scene_owner; print([scene_owner(i, 4) for i in {ids[:64]!r}])"
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip() == str(owners[:64])
    with pytest.raises(ValueError, match="num_workers"):
        RayScorer(0)


def test_products_do_not_depend_on_the_batch() -> None:
    """The scorer's matrix products give each plan the same bits in any batch (BLAS's ``@`` does not)."""
    from rtw_drive.scoring.rowwise import cols_matmul, rows_matmul

    rng = np.random.default_rng(0)
    a, x = rng.normal(size=(5, 40)), rng.normal(size=(40, 300))
    y, b = rng.normal(size=(300, 2, 41)), rng.normal(size=(41, 82))
    np.testing.assert_allclose(cols_matmul(a, x), a @ x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows_matmul(y, b), y @ b, rtol=0, atol=1e-12)
    for lo, hi in ((0, 1), (3, 17), (5, 6), (100, 299)):
        assert np.array_equal(cols_matmul(a, x)[:, lo:hi], cols_matmul(a, x[:, lo:hi]))
        assert np.array_equal(rows_matmul(y, b)[lo:hi], rows_matmul(y[lo:hi], b))


def test_score_matches_local_on_mixed_scenes(scorer, scenes) -> None:
    plans, index = _plans(scenes, 90, seed=0)
    _assert_same(scorer.score_flat(scenes, plans, index), score_flat(scenes, plans, index))
    # the (S, G) form and the single-scene form
    grid = plans[: len(scenes) * 6].reshape(len(scenes), 6, 8, 3)
    _assert_same(scorer.score(scenes, grid), score(scenes, grid))
    _assert_same(scorer.score(scenes[4], grid[4]), score(scenes[4], grid[4]))
    # every scene lives on its owner only, and was sent there once
    stats = scorer.stats()
    assert sum(s["scenes"] for s in stats) == len(scenes)  # the two "test/straight_road" scenes are two entries
    assert [s["received"] for s in stats] == [s["scenes"] for s in stats]
    for k, s in enumerate(stats):
        assert s["scenes"] == sum(scene_owner(sc.scene_id, 2) == k for sc in scenes)


def test_score_options_pass_through(scorer, scenes) -> None:
    plans, index = _plans(scenes, 60, seed=1)
    rng = np.random.default_rng(2)
    previous = plans + rng.normal(0.0, 0.3, plans.shape)
    previous[::4] = np.nan  # "no previous plan"
    bad = plans.copy()
    bad[[3, 17], 2, 0] = np.nan
    for options in (
        {"previous_plans": previous},
        {"navsim_compat": False},
        {"navsim_compat": False, "previous_plans": previous},
    ):
        _assert_same(scorer.score_flat(scenes, plans, index, **options), score_flat(scenes, plans, index, **options))
    _assert_same(scorer.score_flat(scenes, bad, index, on_invalid="zero"), score_flat(scenes, bad, index, on_invalid="zero"))
    s = len(scenes)
    grid, prev = plans[: s * 4].reshape(s, 4, 8, 3), previous[: s * 4].reshape(s, 4, 8, 3)
    _assert_same(scorer.score(scenes, grid, previous_plans=prev), score(scenes, grid, previous_plans=prev))
    with pytest.raises(ValueError, match=r"rows \[3, 17\]"):
        scorer.score_flat(scenes, bad, index)
    with pytest.raises(ValueError, match="unknown scoring option"):
        scorer.score_flat(scenes, plans, index, navsim_compt=False)
    with pytest.raises(ValueError, match="previous_plans must have one row per plan"):
        scorer.score_flat(scenes, plans, index, previous_plans=previous[:5])
    with pytest.raises(ValueError, match="scene_index values"):
        scorer.score_flat(scenes, plans, index + 100)
    empty = scorer.score_flat(scenes, np.zeros((0, 8, 3)), np.zeros(0, dtype=np.int64))
    _assert_same(empty, score_flat(scenes, np.zeros((0, 8, 3)), np.zeros(0, dtype=np.int64)))
    # constructor options apply to every call
    few = index < 3
    with RayScorer(1, num_cpus=ACTOR_CPUS, navsim_compat=False) as corrected:
        got = corrected.score_flat(scenes, plans[few], index[few])
    _assert_same(got, score_flat(scenes, plans[few], index[few], navsim_compat=False))


def test_edited_scene_is_sent_again(scorer) -> None:
    scene = straight_road(scene_id="test/edited")
    plan = constant_velocity_plan(float(scene.ego.speed))[None]
    before = scorer.score(scene, plan)
    add_agent(scene, "vehicle", x=45.0, y=0.0, heading=0.0, speed=0.0)  # a stopped car in the way
    after = scorer.score(scene, plan)
    _assert_same(after, score(scene, plan))
    assert before["nc"][0] == 1.0 and after["nc"][0] < 1.0


def test_a_late_answer_is_an_error_naming_the_actor(scorer) -> None:
    scene = straight_road(scene_id="test/late")
    plans = constant_velocity_plan(10.0)[None]
    scorer.timeout = 1e-6
    try:
        with pytest.raises(ScorerActorError, match=r"did not answer within 1e-06 s while scoring scenes \['test/late'\]"):
            scorer.score(scene, plans)
    finally:
        scorer.timeout = None
    _assert_same(scorer.score(scene, plans), score(scene, plans))  # and the scorer still works


def _grpo_run(scorer, callback=None):
    """A short GRPO run on four training scenes; the model and the last group's metrics."""
    import torch as th

    from sb3_rtw.grpo import GRPO

    th.set_num_threads(1)
    train = rtw_drive.make_scenes("train", rtw_drive.suite_seeds("train")[:4])
    env = DrivingVecEnv(8, scenes=train, scorer=scorer)
    model = GRPO("RunWalkPolicy", env, group_size=4, batch_size=2, policy_kwargs={"net_arch": [16]}, seed=0)
    model.learn(48, callback=callback)
    return model, {k: np.asarray(v) for k, v in model.last_group_metrics.items()}


@pytest.fixture(scope="module")
def local_grpo():
    return _grpo_run(scorer=None)


def _assert_same_model(run, reference) -> None:
    import torch as th

    (model, metrics), (ref_model, ref_metrics) = run, reference
    _assert_same(metrics, ref_metrics)
    state, ref_state = model.policy.state_dict(), ref_model.policy.state_dict()
    assert list(state) == list(ref_state)
    for name, value in state.items():
        assert th.equal(value, ref_state[name]), name


def test_grpo_through_ray_scorer_gives_the_same_model(scorer, local_grpo) -> None:
    _assert_same_model(_grpo_run(scorer=scorer), local_grpo)


def test_dead_actor_is_replaced_or_named(local_ray, scenes, local_grpo) -> None:
    from stable_baselines3.common.callbacks import BaseCallback

    class KillOnce(BaseCallback):
        def __init__(self, target: RayScorer) -> None:
            super().__init__()
            self.target, self.killed = target, False

        def _on_step(self) -> bool:
            if not self.killed and self.num_timesteps >= 16:
                ray.kill(self.target.actors[self.target.owner(scenes[0])])  # the owner of a training scene
                self.killed = True
            return True

    with RayScorer(2, num_cpus=ACTOR_CPUS, max_retries=1) as fragile:
        # killed mid-run with a retry allowed: the actor is replaced, its scenes are sent again, and training ends
        # with the same model as the local scorer's
        callback = KillOnce(fragile)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            run = _grpo_run(scorer=fragile, callback=callback)
        assert callback.killed and sum("replacing it" in str(w.message) for w in caught) == 1
        _assert_same_model(run, local_grpo)

        # without retries: an error that names the actor and the scenes it was scoring
        fragile.max_retries = 0
        plans, index = _plans(scenes[:2], 16, seed=3)  # training scenes, already on their owner
        k = fragile.owner(scenes[0])
        ray.kill(fragile.actors[k])
        expected = sorted({scenes[i].scene_id for i in set(index.tolist()) if fragile.owner(scenes[i]) == k})
        with pytest.raises(ScorerActorError, match=rf"scoring actor {k} of 2 \({fragile._name(k)}\) died") as info:
            fragile.score_flat(scenes, plans, index)
        assert info.value.actor == k and sorted(set(info.value.scene_ids)) == expected
        assert repr(expected[0]) in str(info.value)


def test_vec_env_takes_any_scorer_object() -> None:
    """``scorer=`` takes a local :class:`rtw_drive.Scorer` too (its options then apply); a wrong object is refused."""
    train = rtw_drive.make_scenes("train", rtw_drive.suite_seeds("train")[:2])
    env = DrivingVecEnv(4, scenes=train, scorer=rtw_drive.Scorer(navsim_compat=False))
    env.seed(0)
    env.reset()
    scenes = [env.envs[i].scene for i in range(4)]  # before the step's auto-reset
    plans = np.stack([s.human_plan for s in scenes]).astype(np.float32)
    _, rewards, _, infos = env.step(plans)
    expected = score_flat(scenes, plans.astype(np.float64), np.arange(4), navsim_compat=False)
    np.testing.assert_array_equal(rewards, expected["pdms"].astype(np.float32))
    assert [info["metrics"]["ep"] for info in infos] == expected["ep"].tolist()
    with pytest.raises(ValueError, match="scorer must be None or have a score_flat"):
        DrivingVecEnv(2, scenes=train, scorer=object())


#: a budget far below ``--quick``'s (which takes minutes): 1 seed, 2 updates of 4 queries x 2 plans per recipe
TINY_RECIPES = dict(
    seeds=(0,), epochs=1.0, n_scenes=8, curve_scenes=4, rl_scenes=8, n_envs=8, group_size=2, batch_size=4,
    minibatch_size=4, sft_scenes=40, sft_epochs=2, sft_batch_size=16,
)  # fmt: skip


def test_cli_recipes_on_ray_matches_the_sequential_run(local_ray, tmp_path, monkeypatch, capsys) -> None:
    """``sb3-rtw recipes --quick --ray`` (with the --quick budget made tiny) gives the sequential run's tables."""
    import json

    import torch as th

    from sb3_rtw import cli
    from sb3_rtw.experiments import recipe_table as rc
    from sb3_rtw.grpo import GRPO

    monkeypatch.setattr(rc.RecipesConfig, "quick", classmethod(lambda cls, **o: cls(**{**TINY_RECIPES, **o})))
    argv = ["recipes", "--quick", "--seeds", "0", "--no-ppo", "--no-progress-bar"]
    assert cli.main([*argv, "--out", str(tmp_path / "seq")]) == 0
    assert cli.main([*argv, "--ray", "--out", str(tmp_path / "ray")]) == 0  # joins the running Ray, leaves it on
    assert ray.is_initialized()
    assert cli.main([*argv, "--ray", "--workers", "2", "--out", str(tmp_path / "bad")]) == 2
    assert "--ray" in capsys.readouterr().err
    summaries = {}
    for name in ("seq", "ray"):
        with open(tmp_path / name / "recipes.json") as f:
            summaries[name] = json.load(f)
    assert list(summaries["ray"]["recipes"]) == ["sft", *rc.RECIPE_NAMES]
    for key in ("recipes", "paired", "curves", "epochs_to_best_baseline", "transitions"):
        assert summaries["ray"][key] == summaries["seq"][key], key
    for row in rc.RECIPE_NAMES:
        a = GRPO.load(tmp_path / "ray" / "seed_0" / row / "final.zip", device="cpu").policy.state_dict()
        b = GRPO.load(tmp_path / "seq" / "seed_0" / row / "final.zip", device="cpu").policy.state_dict()
        assert list(a) == list(b) and all(th.equal(a[k], b[k]) for k in a), row
