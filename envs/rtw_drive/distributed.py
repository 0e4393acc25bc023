"""Scoring on a Ray cluster: :class:`RayScorer` (optional extra ``[ray]``, docs/distributed.md).

Each scene's scorer cache (map masks, agent arrays, the reference trajectories' and the human trajectory's
scores) costs memory and time to build, so a large scene set is split between worker actors: every scene has one
owner (:func:`scene_owner`, a fixed hash of its ``scene_id``, the same in every process and on every run), which
receives the scene once, builds its cache once and scores every plan made on it. :meth:`RayScorer.score` and
:meth:`RayScorer.score_flat` take and return what :func:`rtw_drive.score` and
:func:`rtw_drive.scoring.score_flat` do, bit for bit: every plan is scored by the same function, on a batch of
its owner's scenes, and rows do not depend on the other rows of a batch.

``DrivingVecEnv(..., scorer=RayScorer(...))`` makes training score through it unchanged.

The scoring options (``on_invalid``, ``navsim_compat`` and whatever else :func:`rtw_drive.scoring.score_flat`
takes) are passed through as they are: given to the constructor they apply to every call, given to a call they
override those. Options with one row per plan (``previous_plans``: the names in ``per_plan``) are split with the
plans; options with one entry per scene of the call (the names in ``per_scene``) are split with the scenes.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import pickle
import time
import uuid
import warnings
import weakref
from collections.abc import Sequence
from typing import Any

import numpy as np

from rtw_drive.scenes.scene import N_PLAN, Scene

#: Options of the local scorer that hold one row per plan (split with the plans).
PER_PLAN_OPTIONS: tuple[str, ...] = ("previous_plans",)

_CACHE_ATTR = "_rtw_cache"  # the scorer's per-scene cache entry (never part of a scene's content)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("rtw_drive.distributed needs Ray: pip install 'sb3-rtw[ray]'") from exc
    return ray


def scene_owner(scene_id: str, num_workers: int) -> int:
    """The worker that owns a scene: a fixed hash (BLAKE2b) of its id modulo ``num_workers``.

    Unlike Python's ``hash`` of a string, it is the same in every process and on every run.

    :param scene_id: the scene's ``scene_id``
    :param num_workers: number of workers
    :return: the owner's index in ``[0, num_workers)``
    """
    digest = hashlib.blake2b(str(scene_id).encode("utf-8"), digest_size=8).digest()
    return int.from_bytes(digest, "little") % int(num_workers)


def scene_digest(scene: Scene) -> str:
    """A digest of a scene's content (everything but the scorer's cache), to tell apart two scenes that share a
    ``scene_id`` (hand-made test scenes, a scene edited after it was sent)."""
    state = {k: v for k, v in scene.__dict__.items() if k != _CACHE_ATTR}
    return hashlib.blake2b(pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL), digest_size=16).hexdigest()


def _rss_bytes() -> int:
    """Resident memory of this process (Linux /proc; else the peak from getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):  # pragma: no cover - not Linux
        import resource

        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


class ScorerActorError(RuntimeError):
    """A scoring actor died (or did not answer in time); names the actor and the scenes it was scoring.

    :param message: the explanation
    :param actor: index of the actor
    :param actor_name: the actor's Ray name
    :param scene_ids: ids of the scenes of the failed call that the actor owns
    """

    def __init__(self, message: str, actor: int, actor_name: str, scene_ids: list[str]) -> None:
        super().__init__(message)
        self.actor = actor
        self.actor_name = actor_name
        self.scene_ids = scene_ids


class ScoringWorker:
    """The body of a scoring actor: holds its shard of scenes (keyed by id and content digest) and their caches.

    Used through :class:`RayScorer`; plain Python, so it can also be tested without Ray.

    :param name: the actor's name (for messages)
    """

    def __init__(self, name: str = "") -> None:
        import rtw_drive.scoring  # noqa: F401  (ready means ready to score)

        self.name = name
        self.scenes: dict[tuple[str, str], Scene] = {}
        self.received = 0  # scenes received (a scene sent twice would count twice)
        self.calls = 0
        self.cache_seconds = 0.0

    def ready(self) -> dict[str, Any]:
        import socket

        return {"name": self.name, "pid": os.getpid(), "host": socket.gethostname()}

    def _add(self, new: Sequence[tuple[tuple[str, str], Scene]]) -> None:
        for key, scene in new:
            self.received += 1
            self.scenes.setdefault(tuple(key), scene)

    def prepare(self, new: Sequence[tuple[tuple[str, str], Scene]], options: dict[str, Any]) -> float:
        """Store scenes and build their caches now (by scoring each scene's human plan once with ``options``);
        returns the seconds it took."""
        from rtw_drive.scoring import score_flat

        self._add(new)
        scenes = [self.scenes[tuple(k)] for k, _ in new]
        t0 = time.perf_counter()
        if scenes:
            plans = np.stack([np.asarray(s.human_plan, dtype=np.float64) for s in scenes])
            score_flat(scenes, plans, np.arange(len(scenes)), **options)
        seconds = time.perf_counter() - t0
        self.cache_seconds += seconds
        return seconds

    def score_flat(
        self,
        new: Sequence[tuple[tuple[str, str], Scene]],
        keys: Sequence[tuple[str, str]],
        plans: np.ndarray,
        scene_index: np.ndarray,
        options: dict[str, Any],
    ) -> dict[str, np.ndarray]:
        """Score ``plans`` on ``[scenes[k] for k in keys][scene_index]`` after storing the ``new`` scenes."""
        from rtw_drive.scoring import score_flat

        self._add(new)
        self.calls += 1
        scenes = [self.scenes[tuple(k)] for k in keys]
        return score_flat(scenes, plans, scene_index, **options)

    def stats(self) -> dict[str, Any]:
        """Scenes held, scenes received, calls, seconds spent building caches in :meth:`prepare`, the process's CPU
        seconds and resident memory (bytes)."""
        return {
            "name": self.name,
            "pid": os.getpid(),
            "scenes": len(self.scenes),
            "received": self.received,
            "calls": self.calls,
            "cache_seconds": self.cache_seconds,
            "cpu_seconds": time.process_time(),
            "rss_bytes": _rss_bytes(),
        }


def _score_flat_options() -> set[str]:
    from rtw_drive.scoring import score_flat

    params = inspect.signature(score_flat).parameters.values()
    return {p.name for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)} - {"scenes", "plans", "scene_index"}


class RayScorer:
    """Score plans on Ray worker actors, each owning a shard of the scenes; returns what the local scorer returns.

    :param num_workers: number of scoring actors
    :param address: the Ray cluster to join when Ray is not initialised yet, as ``ray.init`` takes it: ``"auto"`` (the
        cluster that ``ray start`` started on this machine), ``"host:6379"``, ``"ray://host:10001"`` (Ray Client),
        ``"local"`` (a new local Ray); None: ``RAY_ADDRESS``, else the cluster last started on this machine, else a
        new local Ray. Ignored when Ray is initialised already.
    :param num_cpus: CPUs each actor reserves
    :param max_retries: how many times, within one call, a dead actor is replaced by a fresh one (its scenes are then
        sent again) before :class:`ScorerActorError` is raised; 0 raises at once
    :param timeout: seconds a call waits for the actors' answers (None: as long as they live; Ray reports a
        dead actor, so a call does not hang on one); past it, :class:`ScorerActorError`
    :param start_timeout: seconds to wait for an actor to start (a cluster without free CPUs), else
        :class:`ScorerActorError`
    :param per_plan: names of options with one row per plan, split with the plans
    :param per_scene: names of options with one entry per scene of the call, split with the scenes
    :param actor_options: extra ``ray.remote`` options of the actors (e.g. ``{"memory": 8 * 2**30}``,
        ``{"scheduling_strategy": "SPREAD"}``)
    :param score_options: scoring options for every call (``on_invalid``, ``navsim_compat``, ...: the keywords of
        :func:`rtw_drive.scoring.score_flat`)
    """

    def __init__(
        self,
        num_workers: int = 2,
        *,
        address: str | None = None,
        num_cpus: float = 1.0,
        max_retries: int = 1,
        timeout: float | None = None,
        start_timeout: float = 120.0,
        per_plan: Sequence[str] = PER_PLAN_OPTIONS,
        per_scene: Sequence[str] = (),
        actor_options: dict[str, Any] | None = None,
        **score_options: Any,
    ) -> None:
        if isinstance(num_workers, bool) or not isinstance(num_workers, (int, np.integer)) or num_workers < 1:
            raise ValueError(f"num_workers must be a positive integer, got {num_workers!r}")
        if isinstance(max_retries, bool) or not isinstance(max_retries, (int, np.integer)) or max_retries < 0:
            raise ValueError(f"max_retries must be a non-negative integer, got {max_retries!r}")
        if timeout is not None and not timeout > 0:
            raise ValueError(f"timeout must be None or > 0 seconds, got {timeout!r}")
        if not start_timeout > 0:
            raise ValueError(f"start_timeout must be > 0 seconds, got {start_timeout!r}")
        self._allowed = _score_flat_options()
        self.per_plan, self.per_scene = tuple(per_plan), tuple(per_scene)
        self._check_options(score_options, "score_options")
        ray = _import_ray()
        if not ray.is_initialized():
            ray.init(address=address)
        self.num_workers = int(num_workers)
        self.max_retries = int(max_retries)
        self.timeout, self.start_timeout = timeout, float(start_timeout)
        self.score_options = dict(score_options)
        self._remote = ray.remote(ScoringWorker)
        self._actor_options = {"num_cpus": num_cpus, "max_restarts": 0, **(actor_options or {})}
        self._prefix = f"rtw-scorer-{uuid.uuid4().hex[:8]}"
        self._generation = [0] * self.num_workers
        self.actors: list[Any] = [self._start(k) for k in range(self.num_workers)]
        self._wait_ready(list(range(self.num_workers)))
        self._sent: list[set[tuple[str, str]]] = [set() for _ in range(self.num_workers)]
        # per scene object: (weak reference, the scorer's cache fingerprint when seen, (scene_id, digest))
        self._seen: dict[int, tuple[weakref.ref, tuple, tuple[str, str]]] = {}

    # ------------------------------------------------------------------ actors
    def _name(self, k: int) -> str:
        return f"{self._prefix}-{k}" + (f".{self._generation[k]}" if self._generation[k] else "")

    def _start(self, k: int) -> Any:
        return self._remote.options(name=self._name(k), **self._actor_options).remote(self._name(k))

    def _wait_ready(self, ks: list[int]) -> None:
        ray = _import_ray()
        refs = [self.actors[k].ready.remote() for k in ks]
        done, _ = ray.wait(refs, num_returns=len(refs), timeout=self.start_timeout)
        for k, ref in zip(ks, refs, strict=True):
            if ref not in done:
                raise ScorerActorError(
                    f"scoring actor {k} of {self.num_workers} ({self._name(k)}) did not start within {self.start_timeout:g} s "
                    f"(cluster resources: {ray.available_resources()})",
                    k,
                    self._name(k),
                    [],
                )
            ray.get(ref)

    def _replace(self, k: int) -> None:
        ray = _import_ray()
        try:
            ray.kill(self.actors[k])
        except Exception:  # already gone
            pass
        self._generation[k] += 1
        self.actors[k] = self._start(k)
        self._sent[k] = set()
        self._wait_ready([k])

    def close(self) -> None:
        """Stop the actors (Ray itself keeps running)."""
        ray = _import_ray()
        for actor in self.actors:
            try:
                ray.kill(actor)
            except Exception:
                pass
        self.actors = []

    def __enter__(self) -> RayScorer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __deepcopy__(self, memo: dict[int, Any]) -> RayScorer:
        # a service shared by every copy of an env (GRPO's replay by cloning deep-copies sub-envs)
        return self

    def __copy__(self) -> RayScorer:
        return self

    # ------------------------------------------------------------------ scenes
    def _check_options(self, options: dict[str, Any], name: str) -> None:
        unknown = sorted(set(options) - self._allowed)
        if unknown:
            raise ValueError(f"{name}: unknown scoring option(s) {unknown}; the scorer takes {sorted(self._allowed)}")

    def _key(self, scene: Scene) -> tuple[str, str]:
        """(scene_id, content digest) of a scene; the digest is computed once per scene object and again only
        when the scene's parts are replaced (the rule of the local scorer's cache)."""
        from rtw_drive.scoring.cache import same_fingerprint, scene_fingerprint

        if not isinstance(scene, Scene):
            raise ValueError(f"scenes must be rtw_drive.Scene objects, got {type(scene).__name__}")
        fp = scene_fingerprint(scene)
        entry = self._seen.get(id(scene))
        if entry is not None and entry[0]() is scene and same_fingerprint(entry[1], fp):
            return entry[2]
        key = (str(scene.scene_id), scene_digest(scene))
        oid = id(scene)
        self._seen[oid] = (weakref.ref(scene, lambda _, oid=oid: self._seen.pop(oid, None)), fp, key)
        return key

    def owner(self, scene: Scene) -> int:
        """The index of the actor that owns ``scene`` (:func:`scene_owner` of its id)."""
        return scene_owner(scene.scene_id, self.num_workers)

    def prepare(self, scenes: Sequence[Scene], **options: Any) -> float:
        """Send the scenes to their owners and build their caches there now (for this scorer's options, updated by
        ``options``); returns the seconds the actors spent, added up."""
        options = self._call_options(options)
        scalar = {k: v for k, v in options.items() if k not in self.per_plan and k not in self.per_scene}
        groups: dict[int, list[tuple[tuple[str, str], Scene]]] = {}
        queued: set[tuple[str, str]] = set()
        for scene in scenes:
            key = self._key(scene)
            k = scene_owner(key[0], self.num_workers)
            if key not in self._sent[k] and key not in queued:
                queued.add(key)
                groups.setdefault(k, []).append((key, scene))
        refs = {k: self.actors[k].prepare.remote(new, scalar) for k, new in groups.items()}
        total = 0.0
        for k, ref in refs.items():
            total += self._get(k, ref, [key[0] for key, _ in groups[k]])
            self._sent[k].update(key for key, _ in groups[k])
        return float(total)

    def stats(self) -> list[dict[str, Any]]:
        """Per actor (:meth:`ScoringWorker.stats`): name, pid, scenes held, scenes received, calls, cache-building
        seconds, CPU seconds, resident memory (bytes)."""
        ray = _import_ray()
        return ray.get([a.stats.remote() for a in self.actors])

    # ------------------------------------------------------------------ scoring
    def _call_options(self, options: dict[str, Any]) -> dict[str, Any]:
        self._check_options(options, "options")
        return {**self.score_options, **options}

    def _get(self, k: int, ref: Any, scene_ids: list[str]) -> Any:
        ray = _import_ray()
        try:
            return ray.get(ref, timeout=self.timeout)
        except ray.exceptions.GetTimeoutError as exc:
            raise ScorerActorError(
                f"scoring actor {k} of {self.num_workers} ({self._name(k)}) did not answer within {self.timeout:g} s "
                f"while scoring scenes {_shown(scene_ids)}",
                k,
                self._name(k),
                scene_ids,
            ) from exc
        except ray.exceptions.RayActorError as exc:
            raise ScorerActorError(
                f"scoring actor {k} of {self.num_workers} ({self._name(k)}) died while scoring scenes {_shown(scene_ids)}: "
                f"{type(exc).__name__}",
                k,
                self._name(k),
                scene_ids,
            ) from exc

    def score_flat(
        self, scenes: Sequence[Scene], plans: np.ndarray, scene_index: np.ndarray, **options: Any
    ) -> dict[str, np.ndarray]:
        """Score N plans, each against its own scene, on the scenes' owners (the flat form, as
        :func:`rtw_drive.scoring.score_flat`; what :class:`~rtw_drive.vec_env.DrivingVecEnv` calls).

        :param scenes: the scenes
        :param plans: (N, 8, 3) ego-frame plans
        :param scene_index: (N,) index into ``scenes`` for each plan
        :param options: scoring options for this call (override the constructor's)
        :return: what :func:`rtw_drive.scoring.score_flat` returns: the same keys, dtypes and values
        """
        options = self._call_options(options)
        plans = np.asarray(plans, dtype=np.float64)
        scene_index = np.asarray(scene_index)
        self._check_flat(scenes, plans, scene_index, options)
        if len(plans) == 0:
            from rtw_drive.scoring import score_flat

            return score_flat(list(scenes), plans, scene_index.astype(np.int64), **options)
        work = self._shards(scenes, plans, scene_index, options)
        return _gather(self._run(work), work, len(plans))

    def _check_flat(self, scenes: Sequence[Scene], plans: np.ndarray, scene_index: np.ndarray, options: dict) -> None:
        if plans.ndim != 3 or plans.shape[1:] != (N_PLAN, 3):
            raise ValueError(f"plans must have shape (N, {N_PLAN}, 3), got {plans.shape}")
        n = len(plans)
        if scene_index.shape != (n,) or (n and not np.issubdtype(scene_index.dtype, np.integer)):
            raise ValueError(f"scene_index must be an integer array of shape ({n},), got {scene_index.shape}")
        if n and (scene_index.min() < 0 or scene_index.max() >= len(scenes)):
            raise ValueError(
                f"scene_index values must be in [0, {len(scenes)}), got range [{scene_index.min()}, {scene_index.max()}]"
            )
        if options.get("on_invalid", "raise") == "raise" and n and not np.isfinite(plans).all():
            bad = np.flatnonzero(~np.isfinite(plans).all(axis=(1, 2)))
            raise ValueError(
                f"plans contain NaN or inf (rows {bad[:10].tolist()}); pass on_invalid='zero' to score them 0 instead"
            )
        for name in self.per_plan:
            if options.get(name) is not None and len(options[name]) != n:
                raise ValueError(f"{name} must have one row per plan ({n}), got shape {np.shape(options[name])}")
        for name in self.per_scene:
            if options.get(name) is not None and len(options[name]) != len(scenes):
                raise ValueError(f"{name} must have one entry per scene ({len(scenes)}), got {len(options[name])}")

    def _shards(
        self, scenes: Sequence[Scene], plans: np.ndarray, scene_index: np.ndarray, options: dict
    ) -> dict[int, dict[str, Any]]:
        """Per owner: its plans' rows, its scenes (keys and objects), its plans, their index into its scenes, options."""
        used, inverse = np.unique(scene_index, return_inverse=True)
        inverse = inverse.reshape(-1)
        keys = [self._key(scenes[i]) for i in used]
        owner = np.array([scene_owner(key[0], self.num_workers) for key in keys])
        plan_owner = owner[inverse]
        rows_of = {name: np.asarray(options[name]) for name in self.per_plan if options.get(name) is not None}
        # group scenes and plans by owner with one stable sort each (the callers' order is kept within a group)
        scene_order, plan_order = np.argsort(owner, kind="stable"), np.argsort(plan_owner, kind="stable")
        actors, scene_counts = np.unique(owner, return_counts=True)
        plan_counts = np.bincount(plan_owner, minlength=self.num_workers)[actors]
        pos = np.empty(len(used), dtype=np.int64)  # each used scene's position within its owner's list
        work: dict[int, dict[str, Any]] = {}
        for k, local, rows in zip(
            actors.tolist(),
            np.split(scene_order, np.cumsum(scene_counts)[:-1]),
            np.split(plan_order, np.cumsum(plan_counts)[:-1]),
            strict=True,
        ):
            pos[local] = np.arange(len(local))
            shard_options = dict(options)
            for name, value in rows_of.items():
                shard_options[name] = value[rows]
            for name in self.per_scene:
                if options.get(name) is not None:
                    shard_options[name] = [options[name][int(used[j])] for j in local]
            work[k] = {
                "rows": rows,
                "keys": [keys[j] for j in local],
                "scenes": [scenes[int(used[j])] for j in local],
                "plans": plans[rows],
                "index": pos[inverse[rows]],
                "options": shard_options,
            }
        return work

    def _submit(self, k: int, w: dict[str, Any]) -> Any:
        w["new"] = [(key, s) for key, s in zip(w["keys"], w["scenes"], strict=True) if key not in self._sent[k]]
        return self.actors[k].score_flat.remote(w["new"], w["keys"], w["plans"], w["index"], w["options"])

    def _run(self, work: dict[int, dict[str, Any]]) -> dict[int, dict[str, np.ndarray]]:
        """Send every shard to its owner and collect the answers; a dead actor is replaced (``max_retries``) or named."""
        ray = _import_ray()
        refs = {k: self._submit(k, w) for k, w in work.items()}
        results: dict[int, dict[str, np.ndarray]] = {}
        try:  # the usual case: every actor answers, fetched in one call
            results = dict(zip(refs, ray.get(list(refs.values()), timeout=self.timeout), strict=True))
            refs = {}
        except ray.exceptions.GetTimeoutError as exc:
            _, late = ray.wait(list(refs.values()), num_returns=len(refs), timeout=0)
            k = next(k for k, ref in refs.items() if ref in late)
            ids = [key[0] for key in work[k]["keys"]]
            raise ScorerActorError(
                f"scoring actor {k} of {self.num_workers} ({self._name(k)}) did not answer within {self.timeout:g} s "
                f"while scoring scenes {_shown(ids)}",
                k,
                self._name(k),
                ids,
            ) from exc
        except ray.exceptions.RayActorError:
            pass  # find which actor died, one by one, below
        for k in results:
            self._sent[k].update(key for key, _ in work[k]["new"])
        retries = dict.fromkeys(work, 0)
        while refs:
            k, ref = next(iter(refs.items()))
            try:
                results[k] = self._get(k, ref, [key[0] for key in work[k]["keys"]])
            except ScorerActorError as exc:
                if retries[k] >= self.max_retries or isinstance(exc.__cause__, ray.exceptions.GetTimeoutError):
                    raise
                retries[k] += 1
                warnings.warn(f"{exc}; replacing it and sending its scenes again (retry {retries[k]} of {self.max_retries})")
                self._replace(k)
                refs[k] = self._submit(k, work[k])
                continue
            self._sent[k].update(key for key, _ in work[k]["new"])
            del refs[k]
        return results

    def score(self, scenes: Sequence[Scene] | Scene, plans: np.ndarray, **options: Any) -> dict[str, np.ndarray]:
        """Score G plans for each of S scenes (or G plans of one scene), as :func:`rtw_drive.score` does.

        :param scenes: S scenes, or one :class:`~rtw_drive.Scene`
        :param plans: (S, G, 8, 3) ego-frame plans; (G, 8, 3) for one scene
        :param options: scoring options for this call; the ``per_plan`` ones shaped as ``plans`` up to the plan axes
        :return: what :func:`rtw_drive.score` returns, each (S, G), or (G,) for one scene
        """
        if isinstance(scenes, Scene):
            plans = np.asarray(plans, dtype=np.float64)
            if plans.ndim != 3 or plans.shape[1:] != (N_PLAN, 3):
                raise ValueError(f"plans must have shape (G, {N_PLAN}, 3) for one scene, got {plans.shape}")
            wrapped = {}
            for k, v in options.items():
                if v is not None and k in self.per_plan:
                    v = np.asarray(v)[None]
                elif v is not None and k in self.per_scene:
                    v = [v]
                wrapped[k] = v
            out = self.score([scenes], plans[None], **wrapped)
            return {k: v[0] for k, v in out.items()}
        scenes = list(scenes)
        s = len(scenes)
        plans = np.asarray(plans, dtype=np.float64)
        if plans.ndim != 4 or plans.shape[0] != s or plans.shape[2:] != (N_PLAN, 3):
            raise ValueError(f"plans must have shape (S, G, {N_PLAN}, 3) with S = len(scenes) = {s}, got {plans.shape}")
        g = plans.shape[1]
        flat_options = dict(options)
        for name in self.per_plan:
            value = {**self.score_options, **options}.get(name)
            if value is None:
                continue
            value = np.asarray(value)
            if value.shape[:2] != (s, g):
                raise ValueError(f"{name} must have the shape of plans {plans.shape}, got {value.shape}")
            flat_options[name] = value.reshape(s * g, *value.shape[2:])
        flat = self.score_flat(scenes, plans.reshape(s * g, N_PLAN, 3), np.repeat(np.arange(s), g), **flat_options)
        return {k: v.reshape(s, g, *v.shape[1:]) for k, v in flat.items()}


def _shown(ids: list[str], limit: int = 8) -> str:
    head = ", ".join(repr(i) for i in ids[:limit])
    return f"[{head}{', ...' if len(ids) > limit else ''}] ({len(ids)} scenes)"


def _gather(results: dict[int, dict[str, np.ndarray]], work: dict[int, dict[str, Any]], n: int) -> dict[str, np.ndarray]:
    """The actors' (n_k, ...) answers put back in the callers' row order; every row must come back."""
    first = results[min(results)]
    out: dict[str, np.ndarray] = {}
    for name, value in first.items():
        value = np.asarray(value)
        out[name] = np.empty((n, *value.shape[1:]), dtype=value.dtype)
    filled = np.zeros(n, dtype=bool)
    for k, res in results.items():
        rows = work[k]["rows"]
        if set(res) != set(out):
            raise RuntimeError(f"scoring actor {k} returned keys {sorted(res)}, expected {sorted(out)}")
        for name, value in res.items():
            value = np.asarray(value)
            if value.shape[:1] != (len(rows),):
                raise RuntimeError(f"scoring actor {k} returned {name} of shape {value.shape} for {len(rows)} plans")
            out[name][rows] = value
        filled[rows] = True
    if not filled.all():  # pragma: no cover - every row has an owner by construction
        raise RuntimeError(f"rows {np.flatnonzero(~filled)[:10].tolist()} were not scored")
    return out
