"""Group replay: start ``group_size`` episodes from the identical state (the one place replay lives).

GRPO compares the returns of the samples of one group, so every member of a group must start from the same
state; otherwise the group advantage mixes "better action" with "easier start" and the gradient is noise.
Two mechanisms:

``"seed"``
    Set the base VecEnv's per-slot reset seeds (``venv._seeds[i]``, as SB3's ``VecEnv.seed`` does) to the
    query's seed for every member slot, then call ``env.reset()`` on the top of the wrapper stack (so
    ``VecNormalize`` / ``VecMonitor`` keep their bookkeeping). Works in-process and across processes
    (``DummyVecEnv``, ``SubprocVecEnv``, rtw_drive's ``DrivingVecEnv``), but only for envs whose
    ``reset(seed=s)`` determines the start state.
``"clone"``
    After ``env.reset()``, deep-copy the query's leader sub-env (the gym env at its start state, wrappers
    included) into the member slots of the in-process ``DummyVecEnv`` (found by unwrapping
    ``VecEnvWrapper.venv``) and copy the leader's observation row. A snapshot is kept per query, so a group
    may span several waves of slots (``group_size > n_envs``); :meth:`GroupReplay.snapshot` /
    :meth:`GroupReplay.restore` also allow branching a group mid-episode. Needs an in-process VecEnv and a
    deep-copyable env. This is what SB3's ``IdentityEnv`` needs: it draws its state from its action space's
    generator, which ``reset(seed)`` does not touch.

``"auto"`` picks ``"seed"`` when the env exposes ``query_seeds`` (attribute of the VecEnv or, via
``get_attr``, of its sub-envs) or when its reset is deterministic by :func:`probe_deterministic_reset`,
else ``"clone"`` when cloning is possible, else raises a ``ValueError`` explaining why.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

REPLAY_MODES = ("auto", "seed", "clone")

#: number of seeds the reset-determinism probe tries (each with two resets of every slot)
N_PROBES = 16


def unwrap_base_vec_env(env: VecEnv) -> VecEnv:
    """The innermost VecEnv under any ``VecEnvWrapper`` (``VecNormalize``, ``VecMonitor``, ...)."""
    while isinstance(env, VecEnvWrapper):
        env = env.venv
    return env


def env_query_seeds(env: VecEnv) -> np.ndarray | None:
    """The finite list of query seeds the env exposes as ``query_seeds``, or None.

    Looked up on the VecEnv itself (``VecEnvWrapper`` forwards attributes to the wrapped VecEnv), then on its
    first sub-env with ``get_attr``.
    """
    seeds = None
    try:
        seeds = env.query_seeds
    except AttributeError:
        # has_attr asks the sub-envs without raising (a failing get_attr would kill a SubprocVecEnv worker)
        if env.has_attr("query_seeds"):
            seeds = env.get_attr("query_seeds", indices=[0])[0]
    if seeds is None:
        return None
    seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
    if seeds.size == 0:
        raise ValueError("query_seeds: the env exposes an empty list of query seeds")
    return seeds


def take_row(obs: np.ndarray | dict[str, np.ndarray], index: Any) -> np.ndarray | dict[str, np.ndarray]:
    """Rows ``index`` of a (possibly ``Dict``) batched observation, copied."""
    if isinstance(obs, dict):
        return {key: np.array(value[index], copy=True) for key, value in obs.items()}
    return np.array(obs[index], copy=True)


def put_row(obs: np.ndarray | dict[str, np.ndarray], index: int, row: np.ndarray | dict[str, np.ndarray]) -> None:
    """Write one observation row into a batched observation, in place."""
    if isinstance(obs, dict):
        assert isinstance(row, dict)
        for key in obs:
            obs[key][index] = row[key]
    else:
        obs[index] = row


def _obs_equal(a: np.ndarray | dict[str, np.ndarray], b: np.ndarray | dict[str, np.ndarray]) -> bool:
    if isinstance(a, dict):
        assert isinstance(b, dict)
        return all(np.array_equal(a[key], b[key]) for key in a)
    return np.array_equal(a, b)


def _rows_identical(obs: np.ndarray | dict[str, np.ndarray], rows: Sequence[int]) -> bool:
    first = take_row(obs, rows[0])
    return all(_obs_equal(first, take_row(obs, r)) for r in rows[1:])


def probe_deterministic_reset(env: VecEnv, n_probes: int = N_PROBES, seed: int = 12345) -> bool:
    """Whether ``reset(seed=s)`` determines the first observation of every slot of the env.

    For ``n_probes`` seeds, every slot of the base VecEnv is reset twice with the same seed and all the
    resulting observation rows must be identical. The probe runs on the base VecEnv (bypassing
    ``VecNormalize`` statistics) and then leaves the env to be reset again by the caller.

    Limits: it checks only the *observation* after reset. An env whose hidden state is random while its first
    observation is not (or whose randomness only shows after some steps) passes the probe although seeded
    replay would not reproduce it: expose ``query_seeds`` or pass ``replay="clone"`` for such envs. A random
    observation from a tiny space can match by chance; with ``N_PROBES = 16`` probes of ``2 * n_envs`` rows
    each, a uniform ``Discrete(2)`` observation passes with probability ``2**-16`` at most.

    :param env: the (possibly wrapped) VecEnv
    :param n_probes: number of probe seeds
    :param seed: seed of the generator that draws the probe seeds
    :return: True when every probe reproduced identical observations
    """
    base = unwrap_base_vec_env(env)
    probe_rng = np.random.default_rng(seed)
    rows = list(range(base.num_envs))
    for probe_seed in probe_rng.integers(0, 2**31 - 1, size=n_probes):
        base._seeds = [int(probe_seed)] * base.num_envs
        first = base.reset()
        base._seeds = [int(probe_seed)] * base.num_envs
        second = base.reset()
        if not (
            _rows_identical(first, rows)
            and _rows_identical(second, rows)
            and _obs_equal(take_row(first, 0), take_row(second, 0))
        ):
            return False
    return True


def clone_support(env: VecEnv) -> tuple[bool, str]:
    """Whether the env's sub-envs can be cloned in process, and if not, why."""
    base = unwrap_base_vec_env(env)
    if not isinstance(base, DummyVecEnv):
        return False, (
            f"its sub-envs run in {type(base).__name__}, not in an in-process DummyVecEnv, so they cannot be "
            "deep-copied (SubprocVecEnv runs them in other processes)"
        )
    try:
        copy.deepcopy(base.envs[0])
    except Exception as error:
        return False, f"deep-copying its sub-env failed ({type(error).__name__}: {error})"
    return True, ""


class GroupReplay:
    """Starts the episodes of each wave so that all members of a query (group) share the identical start state.

    :param env: the training VecEnv (possibly wrapped)
    :param mode: ``"auto"``, ``"seed"`` or ``"clone"`` (see the module docstring)
    """

    def __init__(self, env: VecEnv, mode: str = "auto"):
        if mode not in REPLAY_MODES:
            raise ValueError(f"replay must be one of {REPLAY_MODES}, got {mode!r}")
        self.base_env = unwrap_base_vec_env(env)
        self.requested_mode = mode
        self.mode = self._resolve(env, mode)
        self._snapshots: dict[int, tuple[Any, np.ndarray | dict[str, np.ndarray]]] = {}
        self._warned_mismatch = False

    @staticmethod
    def _resolve(env: VecEnv, mode: str) -> str:
        if mode == "seed":
            return "seed"
        clonable, why_not = clone_support(env)
        if mode == "clone":
            if not clonable:
                raise ValueError(f"replay='clone' is not possible for this env: {why_not}. Use replay='seed' or 'auto'.")
            return "clone"
        if env_query_seeds(env) is not None or probe_deterministic_reset(env):
            return "seed"
        if clonable:
            return "clone"
        raise ValueError(
            "GRPO needs every member of a group to start from the identical state (the group advantage compares "
            "returns of samples of the same query), but this env can neither be replayed nor cloned: its "
            f"reset(seed=...) is not deterministic (two resets with the same seed gave different observations) and {why_not}. "
            "Make reset(seed) seed every random generator the env uses (e.g. draw from self.np_random), expose a "
            "`query_seeds` list, or run the env in a DummyVecEnv so that GRPO can clone it (replay='clone')."
        )

    def begin_rollout(self) -> None:
        """Forget the per-query snapshots of the previous rollout."""
        self._snapshots.clear()

    def reset_wave(
        self, env: VecEnv, slot_queries: Sequence[int | None], query_seeds: Sequence[int]
    ) -> np.ndarray | dict[str, np.ndarray]:
        """Reset every slot for a new wave and return the batched first observation.

        :param env: the training VecEnv (top of the wrapper stack; its base must be :attr:`base_env`)
        :param slot_queries: per slot, the query index it runs in this wave (None: unused slot, its steps are discarded)
        :param query_seeds: reset seed of each query index
        :return: the observation of the reset, with every member of a query starting from the same row
        """
        base = self.base_env
        if len(slot_queries) != base.num_envs:
            raise ValueError(f"slot_queries must have one entry per env slot ({base.num_envs}), got {len(slot_queries)}")
        base._seeds = [None if q is None else int(query_seeds[q]) for q in slot_queries]
        obs = env.reset()
        if self.mode == "clone":
            for slot, query in enumerate(slot_queries):
                if query is None:
                    continue
                if query not in self._snapshots:
                    self._snapshots[query] = self.snapshot(slot, obs)
                else:
                    self.restore(slot, obs, self._snapshots[query])
        elif not self._warned_mismatch:
            self._check_identical_starts(obs, slot_queries)
        return obs

    def snapshot(self, slot: int, obs: np.ndarray | dict[str, np.ndarray]) -> tuple[Any, np.ndarray | dict[str, np.ndarray]]:
        """Deep copy of the sub-env in ``slot`` and its observation row (clone mode; also usable mid-episode)."""
        assert isinstance(self.base_env, DummyVecEnv)
        return copy.deepcopy(self.base_env.envs[slot]), take_row(obs, slot)

    def restore(self, slot: int, obs: np.ndarray | dict[str, np.ndarray], snap: tuple[Any, Any]) -> None:
        """Put a fresh copy of a snapshot into ``slot`` and write its observation row into ``obs``."""
        assert isinstance(self.base_env, DummyVecEnv)
        env_copy, row = snap
        self.base_env.envs[slot] = copy.deepcopy(env_copy)
        put_row(obs, slot, row)

    def _check_identical_starts(self, obs: np.ndarray | dict[str, np.ndarray], slot_queries: Sequence[int | None]) -> None:
        # every used slot's row against the row of its query's first slot, in one comparison per observation key
        leader: dict[int, int] = {}
        slots = [slot for slot, query in enumerate(slot_queries) if query is not None]
        first = [leader.setdefault(query, slot) for slot, query in enumerate(slot_queries) if query is not None]
        if len(leader) == len(slots):  # no query has two slots in this wave
            return
        arrays = obs.values() if isinstance(obs, dict) else [obs]
        if not all(np.array_equal(np.asarray(a)[slots], np.asarray(a)[first]) for a in arrays):
            self._warned_mismatch = True
            warnings.warn(
                "GRPO seed replay: slots reset with the same seed started from different observations, so group "
                "advantages compare different start states. The env's reset(seed) is not deterministic; "
                "use replay='clone' (DummyVecEnv) or make reset(seed) seed every generator.",
                stacklevel=3,
            )
