"""The batched scorer's shortcuts give the answers of the plain computations they replace: the per-window broad
phase keeps every (plan, agent) pair that has a candidate in NC's or TTC's culls, LK's counter for all steps at
once equals the step-by-step counter, and the drivable test that tries each point's likeliest polygon first
equals testing every polygon."""

from types import SimpleNamespace

import numpy as np
import pytest
import shapely
from rtw_drive.scenes.generator import make_scenes, suite_seeds
from rtw_drive.scoring import get_cache
from rtw_drive.scoring.api import _track
from rtw_drive.scoring.batch import DRIVABLE, DT, Batch, agent_window_bounds
from rtw_drive.scoring.contacts import CULL_MARGIN, gather_pairs, near_in_windows
from rtw_drive.scoring.geometry import EGO_RADIUS, ego_box
from rtw_drive.scoring.metrics import lane_keeping, ttc


@pytest.fixture(scope="module")
def tracked():
    """Navtest scenes, 16 noisy variants of the human plan each (wide lateral drift, speed scaled 0.3 - 1.8)."""
    scenes = make_scenes("navtest", suite_seeds("navtest")[:12])
    rng = np.random.default_rng(7)
    t = np.arange(1, 9) / 8.0
    plans = []
    for scene in scenes:
        human = np.asarray(scene.human_plan, dtype=np.float64)
        for _ in range(16):
            p = human.copy()
            p[:, 0] *= rng.uniform(0.3, 1.8)
            p[:, 1] += rng.normal(0.0, 3.0) * t**2
            p[:, 2] += rng.normal(0.0, 0.1, 8)
            plans.append(p)
    caches = [get_cache(s) for s in scenes]
    batch = Batch(caches)
    cidx = np.repeat(np.arange(len(scenes)), 16)
    states, _ = _track(batch, cidx, np.stack(plans), True)
    return batch, cidx, states


def _cull_candidates(pairs, states, trig) -> np.ndarray:
    """Per pair: whether NC's same-step cull or one of TTC's projected culls has a candidate (as passes computes
    them)."""
    found = (pairs.valid & (pairs.d2 <= pairs.reach2)).any(axis=1)
    speed = np.abs(states[..., 3])
    vel = np.where(speed >= ttc.MOVING_SPEED, speed, np.nan) * DT
    vx = (vel * trig[0]).astype(np.float32)[pairs.plan]
    vy = (vel * trig[1]).astype(np.float32)[pairs.plan]
    n_t = states.shape[1]
    for k in ttc.PROJECTION_STEPS[1:]:
        dx = pairs.ex[:, : n_t - k] + k * vx[:, : n_t - k] - pairs.ax[:, k:]
        dy = pairs.ey[:, : n_t - k] + k * vy[:, : n_t - k] - pairs.ay[:, k:]
        found |= ((dx * dx + dy * dy <= pairs.reach2) & pairs.valid[:, k:]).any(axis=1)
    return found


def test_window_broad_phase_keeps_every_pair_with_a_cull_candidate(tracked):
    batch, cidx, states = tracked
    centers, _, cos_h, sin_h = ego_box(states)
    wide = gather_pairs(batch, cidx, states, centers)  # the whole-horizon broad phase only
    fine = gather_pairs(batch, cidx, states, centers, (cos_h, sin_h))
    key = lambda p: p.plan * (batch.n_agents + 1) + p.agent
    kept = np.isin(key(wide), key(fine))
    assert np.isin(key(fine), key(wide)).all()  # a subset of the wide pairs ...
    needed = _cull_candidates(wide, states, (cos_h, sin_h))
    assert needed.any() and (~kept).any()  # (the case is not trivial: some pairs matter, some are dropped)
    assert kept[needed].all()  # ... holding every pair that the culls would look at


def test_window_broad_phase_keeps_every_projected_contact_of_random_tracks():
    """Fast agents in every direction: a pair whose TTC projection (or same-step position) comes within the sum of the
    radii of the agent at the projected step is kept (the agents' window boxes reach 0.9 s past each window)."""
    rng = np.random.default_rng(11)
    n, n_a, n_t = 300, 60, 41
    time = np.arange(n_t) * DT
    heading = rng.uniform(-np.pi, np.pi, n)[:, None] + np.cumsum(rng.normal(0.0, 0.05, (n, n_t)), axis=1)
    speed = np.clip(rng.uniform(0.0, 15.0, n)[:, None] + np.cumsum(rng.normal(0.0, 0.5, (n, n_t)), axis=1), 0.0, None)
    states = np.zeros((n, n_t, 9))
    states[..., 2], states[..., 3] = heading, speed
    centers = rng.uniform(-30.0, 30.0, (n, 1, 2)) + np.cumsum(
        np.stack([speed * np.cos(heading), speed * np.sin(heading)], axis=-1) * DT, axis=1
    )
    a_speed, a_head = rng.uniform(0.0, 20.0, n_a), rng.uniform(-np.pi, np.pi, n_a)
    xy = (
        rng.uniform(-40.0, 40.0, (n_a, 1, 2))
        + (a_speed[:, None] * np.stack([np.cos(a_head), np.sin(a_head)], -1))[:, None] * time[None, :, None]
    )
    valid = rng.random((n_a, n_t)) < 0.9
    xyhv = np.zeros((n_a, n_t, 4))
    xyhv[..., :2] = xy
    radius = rng.uniform(1.0, 3.0, n_a)
    batch = SimpleNamespace(
        radius=radius, window_bounds=np.ascontiguousarray(agent_window_bounds(xyhv, valid).transpose(2, 0, 1))
    )
    pi, gid = (g.ravel() for g in np.meshgrid(np.arange(n), np.arange(n_a), indexing="ij"))
    trig = (np.cos(heading), np.sin(heading))
    kept = near_in_windows(batch, states, centers, trig, pi, gid).reshape(n, n_a)
    reach = EGO_RADIUS + radius + CULL_MARGIN
    needed = np.zeros((n, n_a), dtype=bool)
    moving = speed >= ttc.MOVING_SPEED
    for k in ttc.PROJECTION_STEPS:
        p = centers[:, : n_t - k] + k * (speed * DT)[:, : n_t - k, None] * np.stack(trig, -1)[:, : n_t - k]
        d = np.linalg.norm(p[:, None] - xy[None, :, k:], axis=-1)  # (N, A, T - k)
        ok = (d <= reach[None, :, None]) & valid[None, :, k:] & (moving[:, None, : n_t - k] | (k == 0))
        needed |= ok.any(axis=-1)
    assert needed.any() and not kept.all()
    assert kept[needed].all()


def _lane_keeping_loop(far: np.ndarray, inter: np.ndarray, max_steps: int) -> np.ndarray:
    count = np.zeros(far.shape[0], dtype=np.int64)
    worst = np.zeros(far.shape[0], dtype=np.int64)
    for t in range(far.shape[1]):
        count = np.where(inter[:, t], count, np.where(far[:, t], count + 1, 0))
        worst = np.maximum(worst, count)
    return np.where(worst >= max_steps, 0.0, 1.0)


@pytest.mark.parametrize("p_far, p_inter", [(0.5, 0.0), (0.9, 0.1), (0.97, 0.3), (0.99, 0.6)])
def test_lane_keeping_counter_equals_the_step_by_step_counter(p_far, p_inter):
    rng = np.random.default_rng(3)
    far = rng.random((4000, 41)) < p_far
    inter = rng.random((4000, 41)) < p_inter
    for max_steps in (1, 7, 20):
        np.testing.assert_array_equal(lane_keeping.lane_keeping(far, inter, max_steps),
                                      _lane_keeping_loop(far, inter, max_steps))  # fmt: skip


def test_drivable_test_equals_every_polygon_tested(tracked):
    batch, cidx, states = tracked
    _, corners, _, _ = ego_box(states)
    x, y = corners[..., 0].ravel(), corners[..., 1].ravel()
    scene = np.repeat(cidx, corners.shape[1] * 4)
    fast = batch.masks.contains(scene, x, y, which=DRIVABLE)
    slow = np.zeros(len(x), dtype=bool)
    for j, cache in enumerate(batch.caches):
        rows = scene == j
        for poly in cache.masks.polygons[DRIVABLE]:
            slow[rows] |= shapely.contains_xy(poly, x[rows], y[rows])
    assert (~slow).any() and slow.any()
    np.testing.assert_array_equal(fast, slow)
