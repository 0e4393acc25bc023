"""The scorer's scene pool (``rtw_drive.scoring.batch``): one gathered view of a reused scene set, the same scores."""

import numpy as np
import pytest
from rtw_drive import scoring
from rtw_drive.scenes.generator import make_scenes, suite_seeds
from rtw_drive.scoring import batch as batch_mod


@pytest.fixture(scope="module")
def scenes():
    return make_scenes("navtest", suite_seeds("navtest")[:12])


@pytest.fixture(autouse=True)
def fresh_pool():
    batch_mod.clear_batches()
    yield
    batch_mod.clear_batches()


def _plans(scenes, rng):
    human = np.stack([np.asarray(s.human_plan, dtype=np.float64) for s in scenes])
    return human * rng.uniform(0.6, 1.4, (len(scenes), 1, 1))


def _pool_size() -> int:
    return len(batch_mod._POOL.rows)


def test_a_reused_scene_set_is_pooled_with_the_same_scores(scenes):
    rng = np.random.default_rng(0)
    calls = [[scenes[i] for i in rng.permutation(len(scenes))[:6]] for _ in range(12)]
    plans = [_plans(c, rng) for c in calls]
    hits = 0
    for c, p in zip(calls, plans, strict=True):
        caches = [scoring.get_cache(s) for s in c]
        before = batch_mod._POOL.lookup(tuple(map(id, caches)), True)
        hits += before is not None
        pooled = scoring.score(c, p[:, None])
        batch_mod._BATCHES.clear()
        alone = scoring.score_flat(c, p, np.arange(len(c)))
        assert set(pooled) == set(alone)
        for k in alone:  # the same plan gives the same bits whichever gathered view scored it
            np.testing.assert_array_equal(pooled[k][:, 0], alone[k], err_msg=k)
    assert _pool_size() == len(scenes)
    assert hits >= 6  # the pool serves the calls once it holds the set


def test_a_one_pass_sweep_never_builds_the_pool(scenes):
    for i in range(0, len(scenes), 3):
        scoring.score(scenes[i : i + 3], _plans(scenes[i : i + 3], np.random.default_rng(i))[:, None])
    assert batch_mod._POOL.batch is None and _pool_size() == 0


def test_the_pool_builds_no_variant_nobody_asked_for(scenes):
    rng = np.random.default_rng(1)
    for _ in range(6):
        part = [scenes[i] for i in rng.permutation(8)[:6]]
        scoring.score(part, _plans(part, rng)[:, None])
    assert _pool_size() >= 6
    pooled = batch_mod._POOL.batch.caches
    one = scenes[:1]
    out = scoring.score(one, _plans(one, rng)[:, None], navsim_compat=False)
    assert np.isfinite(out["pdms"]).all()
    built = [False in c.variants for c in pooled]
    assert sum(built) <= 1  # only the scene that was scored with navsim_compat=False


def test_an_edited_scene_is_not_scored_from_the_pool():
    part = make_scenes("navtest", suite_seeds("navtest")[20:26])  # its own scenes: this test edits one
    rng = np.random.default_rng(2)
    for _ in range(8):
        sub = [part[i] for i in rng.permutation(6)[:4]]
        scoring.score(sub, _plans(sub, rng)[:, None])
    assert _pool_size() == 6
    plans = _plans(part, rng)[:, None]
    old = scoring.get_cache(part[0])
    part[0].agents = part[0].agents[:1]  # a part replaced: the scene's cache is rebuilt, a new one outside the pool
    assert scoring.get_cache(part[0]) is not old
    assert batch_mod._POOL.lookup(tuple(id(scoring.get_cache(s)) for s in part), True) is None
    after = scoring.score(part, plans)
    batch_mod.clear_batches()
    fresh = scoring.score(part, plans)
    for k in fresh:
        np.testing.assert_array_equal(after[k], fresh[k], err_msg=k)


def test_a_part_replaced_in_place_rebuilds_the_cache():
    """One element of a part list replaced (same list object, same length): a moved agent, an equal copy of a lane."""
    import copy

    (scene,) = make_scenes("navtest", suite_seeds("navtest")[30:31])
    first = scoring.get_cache(scene)
    scene.lanes[0] = copy.deepcopy(scene.lanes[0])  # equal content: the cache stays valid either way
    kept = scoring.get_cache(scene)
    moved = copy.deepcopy(scene.agents[0])
    moved.states = np.asarray(moved.states) + 1.0
    scene.agents[0] = moved
    rebuilt = scoring.get_cache(scene)
    assert rebuilt is not first and rebuilt is not kept
    np.testing.assert_allclose(rebuilt.agent_xyhv[0, :, :2], np.asarray(moved.states)[:, :2])
    assert scoring.get_cache(scene) is rebuilt  # and kept from then on


def test_pool_scenes_pools_a_set_up_front(scenes):
    assert scoring.pool_scenes(scenes[:5]) == 5
    caches = [scoring.get_cache(s) for s in scenes[:5]]
    rows = batch_mod._POOL.lookup(tuple(map(id, caches[::-1])), True)
    np.testing.assert_array_equal(rows, [4, 3, 2, 1, 0])
    assert scoring.pool_scenes(scenes[3:7]) == 7  # the new ones added, the pooled ones kept
    assert scoring.Scorer().prepare(scenes[7:9]) >= 0.0 and _pool_size() == 9
    batch_mod.clear_batches()
    assert scoring.Scorer().prepare(scenes[:2], pool=False) >= 0.0 and _pool_size() == 0
