"""``DrivingEnv``: a one-step gymnasium environment that scores a planned trajectory the way NAVSIM does.

An episode is one query: ``reset(seed)`` picks a scene and returns the planner's observation
(computed from t = 0 and the past only, see :mod:`rtw_drive.observation`); ``step(plan)`` scores the
plan with :func:`rtw_drive.score` and ends the episode (``terminated=True``). The reward is the PDMS by
default; ``info["metrics"]`` holds every key of the metrics contract (``rtw_drive.METRIC_KEYS``,
docs/scoring.md section 8) as floats, plus the scorer's extras.

Action: a plan, ``Box`` of shape ``(8, 3)``, float32: poses ``(x, y, heading)`` at 0.5, 1.0, ..., 4.0 s
in the ego's rear-axle frame at t = 0, in metres and radians. The bounds grow with the time ``t`` of
each pose: ``x`` in ``[-2 t, 40 t]`` (up to 40 m/s forward, a slow reverse), ``y`` in
``[-(2 + 8 t), 2 + 8 t]``, heading in ``[-pi, pi]`` (:data:`ACTION_LOW`, :data:`ACTION_HIGH`). A plan
outside the bounds is still scored as given (SB3 clips a policy's actions to the box).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rtw_drive.observation import (
    BEV_CHANNELS,
    BEV_SIZE,
    OBS_BOUND,
    OBS_DIM,
    OBS_KINDS,
    ObservationCache,
)
from rtw_drive.scenes.scene import N_PLAN, PLAN_DT, Scene

PLAN_SHAPE = (N_PLAN, 3)
_T_PLAN = np.arange(1, N_PLAN + 1, dtype=np.float64) * PLAN_DT
ACTION_LOW = np.stack([-2.0 * _T_PLAN, -(2.0 + 8.0 * _T_PLAN), np.full(N_PLAN, -np.pi)], axis=-1).astype(np.float32)
ACTION_HIGH = np.stack([40.0 * _T_PLAN, 2.0 + 8.0 * _T_PLAN, np.full(N_PLAN, np.pi)], axis=-1).astype(np.float32)
ON_INVALID = ("raise", "zero")
#: sub-scores and aggregates set to 0 for an invalid plan with ``on_invalid="zero"``
SCORE_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "comfort", "lk", "hc", "ec", "pdms", "epdms")

RewardSpec = str | Callable[[dict[str, np.ndarray]], np.ndarray]


# --------------------------------------------------------------------------------------- suites
def _generator() -> Any:
    import rtw_drive.scenes.generator as generator

    return generator


def suite_names() -> tuple[str, ...]:
    return tuple(_generator().SUITES)


def check_suite(suite: str) -> str:
    names = suite_names()
    if suite not in names:
        raise ValueError(f"suite must be one of {list(names)}, got {suite!r}")
    return suite


def _custom_seeds(scenes: Sequence[Scene]) -> np.ndarray:
    """The seeds of a custom scene list: ``metadata["seed"]`` if every scene has a distinct integer one,
    else the positions 0 ... n - 1."""
    seeds = [s.metadata.get("seed") if isinstance(s.metadata, dict) else None for s in scenes]
    if all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in seeds) and len(set(seeds)) == len(seeds):
        return np.asarray(seeds, dtype=np.int64)
    return np.arange(len(scenes), dtype=np.int64)


class SceneStore:
    """Scenes of one split (generated lazily, cached) or of a custom list, with per-scene caches.

    Every environment of the same suite shares one store (:func:`get_store`), so that sub-envs reset
    with the same seed share one :class:`Scene` object, one observation and the scorer's per-scene caches.

    :param suite: a suite name (scenes from :func:`rtw_drive.make_scenes`), or None with ``scenes``
    :param scenes: a custom list of scenes (e.g. from :func:`rtw_drive.load_commonroad`)
    """

    def __init__(self, suite: str | None = None, scenes: Sequence[Scene] | None = None) -> None:
        if scenes is not None:
            scenes = list(scenes)
            if not scenes:
                raise ValueError("scenes must be a non-empty list of Scene")
            for i, s in enumerate(scenes):
                if not isinstance(s, Scene):
                    raise ValueError(f"scenes[{i}] must be a rtw_drive.Scene, got {type(s).__name__}")
            self.suite = None
            self.seeds = _custom_seeds(scenes)
            self._scenes: dict[int, Scene] = {int(k): s for k, s in zip(self.seeds, scenes, strict=True)}
        else:
            if suite is None:
                raise ValueError("give a suite name or a list of scenes")
            self.suite = check_suite(suite)
            self.seeds = np.asarray(_generator().suite_seeds(suite), dtype=np.int64)
            self._scenes = {}
        self.seeds.setflags(write=False)
        self._seed_set = {int(s) for s in self.seeds}
        self._obs: dict[str, ObservationCache] = {}
        self._human: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.seeds)

    def __contains__(self, seed: Any) -> bool:
        try:
            return int(seed) in self._seed_set
        except (TypeError, ValueError):
            return False

    def prefetch(self, seeds: Sequence[int]) -> None:
        """Generate the missing scenes among ``seeds`` in one :func:`make_scenes` call."""
        missing = sorted({int(s) for s in seeds} - set(self._scenes))
        if not missing:
            return
        unknown = [s for s in missing if s not in self._seed_set]
        if unknown:
            where = f"the {self.suite!r} split" if self.suite else "these scenes"
            raise ValueError(f"seeds {unknown[:5]} are not query seeds of {where}")
        for seed, scene in zip(missing, _generator().make_scenes(self.suite, missing), strict=True):
            self._scenes[seed] = scene

    def prefetch_all(self, seeds: Sequence[int] | None = None, obs: str | None = None) -> None:
        """Build the scenes of ``seeds`` (default: every query seed) now, and their observations of kind ``obs``."""
        seeds = self.seeds if seeds is None else seeds
        self.prefetch(seeds)
        if obs is not None:
            for seed in seeds:
                self.observation(seed, obs)

    def scene(self, seed: int) -> Scene:
        seed = int(seed)
        scene = self._scenes.get(seed)
        if scene is None:
            self.prefetch([seed])
            scene = self._scenes[seed]
        return scene

    def observation(self, seed: int, obs: str) -> Any:
        cache = self._obs.get(obs)
        if cache is None:
            # a BEV raster is 74 kB: keep at most 2048 of them
            cache = self._obs[obs] = ObservationCache(obs, max_size=None if obs == "vector" else 2048)
        return cache(self.scene(seed))

    def rows(self, seeds: Sequence[int], obs: str | None) -> tuple[Any, np.ndarray]:
        """The observations of kind ``obs`` (None: none) and the float32 human plans of the scenes of ``seeds``, stacked.

        Each entry of ``seeds`` gets its own row of fresh arrays (``(len(seeds), ...)``; a dict of such arrays for
        ``obs="dict"``): the rows hold what :meth:`observation` and :meth:`human_plan` return, looked up once per
        distinct seed.
        """
        distinct = dict.fromkeys(seeds)
        for k, seed in enumerate(distinct):
            distinct[seed] = k
        where = np.fromiter(map(distinct.__getitem__, seeds), dtype=np.intp, count=len(seeds))
        human = np.stack([self.human_plan(s) for s in distinct])[where]
        if obs is None:
            return None, human
        observations = [self.observation(s, obs) for s in distinct]
        if isinstance(observations[0], dict):
            return {k: np.stack([o[k] for o in observations])[where] for k in observations[0]}, human
        return np.stack(observations)[where], human

    def human_plan(self, seed: int) -> np.ndarray:
        seed = int(seed)
        plan = self._human.get(seed)
        if plan is None:
            plan = self._human[seed] = self.scene(seed).human_plan.astype(np.float32)
            plan.setflags(write=False)
        return plan


_STORES: dict[str, SceneStore] = {}
_LIST_STORES: dict[tuple[int, ...], SceneStore] = {}  # recent custom lists, by the ids of their scenes
_MAX_LIST_STORES = 16


def get_store(suite: str | None = None, scenes: Sequence[Scene] | SceneStore | None = None) -> SceneStore:
    """The shared store of a suite, or the store of a custom scene list (a store is passed through).

    Envs made from the same list of scene objects (e.g. ``DummyVecEnv([lambda: DrivingEnv(scenes=s)] * n)``)
    share one store, so each observation is computed once; the store holds its scenes, so their ids
    stay unique while it is cached.
    """
    if isinstance(scenes, SceneStore):
        return scenes
    if scenes is not None:
        scenes = list(scenes)
        key = tuple(id(s) for s in scenes)
        store = _LIST_STORES.get(key)
        if store is None:
            store = SceneStore(scenes=scenes)
            if len(_LIST_STORES) >= _MAX_LIST_STORES:
                _LIST_STORES.pop(next(iter(_LIST_STORES)))
            _LIST_STORES[key] = store
        return store
    if suite not in _STORES:
        _STORES[check_suite(suite)] = SceneStore(suite=suite)  # type: ignore[arg-type]
    return _STORES[suite]  # type: ignore[index]


# ---------------------------------------------------------------------------------------- spaces
def make_observation_space(obs: str) -> spaces.Space:
    if obs not in OBS_KINDS:
        raise ValueError(f"obs must be one of {list(OBS_KINDS)}, got {obs!r}")
    vector = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(OBS_DIM,), dtype=np.float32)
    bev = spaces.Box(0, 255, shape=(BEV_CHANNELS, BEV_SIZE, BEV_SIZE), dtype=np.uint8)
    if obs == "vector":
        return vector
    if obs == "bev":
        return bev
    return spaces.Dict({"vector": vector, "bev": bev})


def make_action_space() -> spaces.Box:
    return spaces.Box(ACTION_LOW, ACTION_HIGH, shape=PLAN_SHAPE, dtype=np.float32)


# --------------------------------------------------------------------------------------- scoring
def check_plans(plans: Any, n: int | None, on_invalid: str, name: str = "plan") -> tuple[np.ndarray, np.ndarray]:
    """Validate a batch of plans; return them as float64 ``(N, 8, 3)`` and the mask of non-finite plans.

    :param plans: ``(8, 3)`` when ``n`` is None, else ``(n, 8, 3)``
    :raises ValueError: wrong shape, or NaN / inf with ``on_invalid="raise"``
    """
    try:
        arr = np.asarray(plans, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape {PLAN_SHAPE if n is None else (n, *PLAN_SHAPE)}") from exc
    expected = PLAN_SHAPE if n is None else (n, *PLAN_SHAPE)
    if arr.shape != expected:
        raise ValueError(
            f"{name} must have shape {expected} ((x, y, heading) at 0.5 ... 4.0 s in the ego frame), got {arr.shape}"
        )
    arr = arr.reshape(-1, *PLAN_SHAPE)
    bad = ~np.isfinite(arr).all(axis=(1, 2))
    if bad.any() and on_invalid == "raise":
        raise ValueError(
            f"{name} contains NaN or inf (in {int(bad.sum())} of {len(arr)} plans); pass on_invalid='zero' to score such "
            "plans 0 with metrics['invalid'] = 1 instead"
        )
    return arr, bad


_SCORE_FLAT_TAKES_ON_INVALID: bool | None = None


def score_plans(
    scenes: Sequence[Scene],
    plans: np.ndarray,
    scene_index: np.ndarray,
    bad: np.ndarray | None = None,
    scorer: Any | None = None,
) -> dict[str, np.ndarray]:
    """Score flat plans ``(N, 8, 3)`` on ``scenes[scene_index]`` in one :func:`rtw_drive.scoring.score_flat` call.

    Plans flagged in ``bad`` (non-finite) are scored as standing still and then get 0 for every sub-score and
    aggregate (:data:`SCORE_KEYS`) and ``invalid = 1``.

    :param scorer: None (the local :func:`rtw_drive.scoring.score_flat`), or an object whose
        ``score_flat(scenes, plans, scene_index)`` is called instead (:class:`rtw_drive.Scorer`,
        :class:`rtw_drive.distributed.RayScorer`)
    """
    global _SCORE_FLAT_TAKES_ON_INVALID
    from rtw_drive.scoring import score_flat

    if _SCORE_FLAT_TAKES_ON_INVALID is None:
        _SCORE_FLAT_TAKES_ON_INVALID = "on_invalid" in inspect.signature(score_flat).parameters
    bad = np.zeros(len(plans), dtype=bool) if bad is None else bad
    if bad.any():
        plans = np.where(bad[:, None, None], 0.0, plans)
    kwargs = {"on_invalid": "raise"} if _SCORE_FLAT_TAKES_ON_INVALID else {}
    if scorer is not None:
        score_flat, kwargs = scorer.score_flat, {}
    raw = score_flat(list(scenes), plans, np.asarray(scene_index, dtype=np.int64), **kwargs)
    n = len(plans)
    out = {k: np.asarray(v, dtype=np.float64) for k, v in raw.items() if np.ndim(v) == 1 and len(v) == n}
    invalid = out.get("invalid", np.zeros(n)).astype(bool) | bad
    if bad.any():
        for k in SCORE_KEYS:
            if k in out:
                out[k] = np.where(bad, 0.0, out[k])
    out["invalid"] = invalid.astype(np.float64)
    return out


def compute_reward(reward: RewardSpec, metrics: dict[str, np.ndarray]) -> np.ndarray:
    """Rewards ``(N,)`` from batched metrics: a metric name, or a callable on the dict of ``(N,)`` arrays."""
    if callable(reward):
        return np.asarray(reward(metrics), dtype=np.float64).reshape(-1)
    return metrics[reward]


def check_reward(reward: Any) -> RewardSpec:
    from rtw_drive import METRIC_KEYS

    if callable(reward) or reward in METRIC_KEYS:
        return reward
    raise ValueError(f"reward must be one of {list(METRIC_KEYS)} or a callable(metrics) -> rewards, got {reward!r}")


def metrics_rows(metrics: dict[str, np.ndarray]) -> list[dict[str, float]]:
    """Split batched metrics into one flat dict of Python floats per plan."""
    keys = list(metrics)
    return [dict(zip(keys, row, strict=True)) for row in zip(*(v.tolist() for v in metrics.values()), strict=True)]


# ----------------------------------------------------------------------------------------- the env
_SEED_STATES: dict[int, dict[str, Any]] = {}
_MAX_SEED_STATES = 1 << 17


def deepcopy_sharing(obj: Any, memo: dict[int, Any], *shared: Any) -> Any:
    """A deep copy of ``obj`` (a ``__deepcopy__`` body) whose copy shares the ``shared`` objects with ``obj``.

    Used so that copies of an env (GRPO's group replay by cloning) share the read-only scene store instead
    of copying every scene. ``None`` entries of ``shared`` are ignored.

    :param obj: the object being copied
    :param memo: the ``deepcopy`` memo
    :param shared: objects the copy refers to as they are
    :return: the copy
    """
    for item in shared:
        if item is not None:
            memo[id(item)] = item
    cls = obj.__class__
    new = cls.__new__(cls)
    memo[id(obj)] = new
    for key, value in obj.__dict__.items():
        setattr(new, key, deepcopy(value, memo))
    return new


def _remember_seed_state(seed: int, rng: np.random.Generator) -> None:
    if type(rng.bit_generator) is not np.random.PCG64:
        return
    if len(_SEED_STATES) >= _MAX_SEED_STATES:
        _SEED_STATES.clear()
    _SEED_STATES[seed] = rng.bit_generator.state


class DrivingEnv(gym.Env):
    """One-step driving environment: observe a scene at t = 0, submit a plan, get its NAVSIM score.

    :param suite: "train", "navtest" or "navhard" (ignored when ``scenes`` is given)
    :param obs: "vector" (float32 ``(OBS_DIM,)``), "bev" (uint8 ``(C, H, W)`` raster) or "dict" (both)
    :param scenes: a custom list of :class:`Scene` (e.g. CommonRoad queries) instead of a suite
    :param reward: the metric used as reward (default "pdms"; any key of ``rtw_drive.METRIC_KEYS``), or a
        callable taking the dict of metric arrays (shape ``(N,)``) and returning ``(N,)`` rewards
    :param on_invalid: "raise" (a NaN / inf plan raises ``ValueError``) or "zero" (it scores 0 and
        ``info["metrics"]["invalid"] == 1``)
    :param render_mode: None or "rgb_array" (a BEV image of the scene and the last plan)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        suite: str = "navtest",
        obs: str = "vector",
        scenes: Sequence[Scene] | SceneStore | None = None,
        reward: RewardSpec = "pdms",
        on_invalid: str = "raise",
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        if on_invalid not in ON_INVALID:
            raise ValueError(f"on_invalid must be one of {list(ON_INVALID)}, got {on_invalid!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.observation_space = make_observation_space(obs)
        self.action_space = make_action_space()
        self.store = get_store(suite, scenes)
        self.suite = self.store.suite
        self.obs_kind = obs
        self.reward = check_reward(reward)
        self.on_invalid = on_invalid
        self.render_mode = render_mode
        self.scene: Scene | None = None
        self.scene_seed: int | None = None
        self.last_plan: np.ndarray | None = None
        self.last_metrics: dict[str, float] | None = None
        # (plan, metrics row, reward) of the next step, set by DrivingVecEnv after its batched scoring
        self._pending: tuple[np.ndarray, dict[str, float], float] | None = None

    @property
    def query_seeds(self) -> np.ndarray:
        """The finite list of scene seeds (the split's seed list, or the custom scenes' seeds)."""
        return self.store.seeds

    def set_reward(self, reward: RewardSpec) -> None:
        """Change the reward: a metric name or a callable on the batched metrics dict."""
        self.reward = check_reward(reward)

    def prefetch(self, seeds: Sequence[int] | None = None) -> None:
        """Generate the scenes of ``seeds`` (default: all query seeds) and their observations now instead of on
        first use (scenes are shared by every env of the suite in this process)."""
        self.store.prefetch_all(seeds, self.obs_kind)

    def get_scene(self, seed: int) -> Scene:
        """The scene of a query seed (generated on first use, then cached)."""
        return self.store.scene(seed)

    def pick_seed(self, seed: int | None) -> int:
        """The scene seed ``reset(seed)`` uses: ``seed`` itself if it is a query seed, else one drawn by
        ``np_random`` (call after seeding ``np_random``)."""
        if seed is not None and seed in self.store:
            return int(seed)
        return int(self.store.seeds[self.np_random.integers(len(self.store.seeds))])

    def _seed_np_random(self, seed: int | None) -> None:
        """``gym.Env.reset(seed=seed)``'s seeding, faster: GRPO reseeds every sub-env at every group, and a
        fresh generator costs ~25 us. The state of a generator freshly seeded with ``seed`` is cached per
        process and copied into this env's generator (the same state ``seeding.np_random(seed)`` gives)."""
        if seed is None or self._np_random is None or isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            super().reset(seed=seed)
            if seed is not None and self._np_random is not None:
                _remember_seed_state(int(seed), self._np_random)
            return
        state = _SEED_STATES.get(int(seed))
        if state is None:
            super().reset(seed=seed)
            _remember_seed_state(int(seed), self._np_random)
        else:
            self._np_random.bit_generator.state = state
            self._np_random_seed = int(seed)

    def _info(self, human_plan: np.ndarray | None = None) -> dict[str, Any]:
        """The episode's info; ``human_plan``: the scene's human plan as an array of the caller's (default a copy of
        the store's)."""
        assert self.scene is not None and self.scene_seed is not None
        return {
            "scene_id": self.scene.scene_id,
            "seed": self.scene_seed,
            "human_plan": self.store.human_plan(self.scene_seed).copy() if human_plan is None else human_plan,
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Pick the scene: the query seed ``seed`` if it is one, else one drawn by the env's ``np_random``.

        ``options={"scene_seed": s}`` selects query seed ``s`` directly (``np_random`` is still seeded by ``seed``).
        """
        self._start_episode(seed, options)
        return self._observation(), self._info()

    def _start_episode(self, seed: int | None, options: dict[str, Any] | None) -> None:
        """:meth:`reset` without building its observation and info: seed ``np_random``, pick the scene.

        ``DrivingVecEnv`` calls it for every sub-env of a reset, then builds the observations and infos of all
        sub-envs at once (one row per sub-env of the same arrays :meth:`reset` would copy).
        """
        if seed is not None:  # (gymnasium's reset(seed=None) leaves np_random as it is)
            self._seed_np_random(seed)
        scene_seed = None if options is None else options.get("scene_seed")
        if scene_seed is not None:
            if scene_seed not in self.store:
                raise ValueError(f"options['scene_seed'] = {scene_seed} is not one of this env's query_seeds")
            self.scene_seed = int(scene_seed)
        else:
            self.scene_seed = self.pick_seed(seed)
        self.scene = self.store.scene(self.scene_seed)
        self.last_plan, self.last_metrics = None, None

    def _observation(self) -> Any:
        obs = self.store.observation(self.scene_seed, self.obs_kind)  # type: ignore[arg-type]
        if isinstance(obs, dict):
            return {k: v.copy() for k, v in obs.items()}
        return obs.copy()

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Score the plan ``action`` (8, 3); the episode ends (``terminated=True``)."""
        if self.scene is None:
            raise RuntimeError("call reset() before step()")
        pending, self._pending = self._pending, None
        if pending is not None:  # scored already, in a batch, by DrivingVecEnv
            plan32, row, reward = pending
        else:
            plans, bad = check_plans(action, None, self.on_invalid)
            metrics = score_plans([self.scene], plans, np.zeros(1, dtype=np.int64), bad)
            reward = float(compute_reward(self.reward, metrics)[0])
            plan32, row = plans[0].astype(np.float32), metrics_rows(metrics)[0]
        self.last_plan, self.last_metrics = plan32, row
        info = self._info()
        info["metrics"] = self.last_metrics
        return self._observation(), reward, True, False, info

    def __deepcopy__(self, memo: dict[int, Any]) -> DrivingEnv:
        """A copy sharing the (read-only) scene store and current scene; the rest (``np_random``, ...) is copied."""
        return deepcopy_sharing(self, memo, self.store, self.scene)

    def render(self) -> np.ndarray | None:
        """An RGB BEV image ``(H, W, 3)`` of the current scene, the human plan and the last plan with its PDMS."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self.scene is None:
            raise RuntimeError("call reset() before render()")
        from rtw_drive.render import render_bev

        plans = labels = scores = None
        if self.last_plan is not None:
            plans, labels = [self.last_plan], ["Plan"]
            scores = None if self.last_metrics is None else [self.last_metrics.get("pdms", float("nan"))]
        return render_bev(self.scene, plans=plans, labels=labels, scores=scores)
