"""Planning rewards of the Run-then-Walk schedule: pure, vectorised functions of the metrics contract.

Every scored plan yields a flat mapping of floats (or of numpy arrays, one entry per plan) with at least
the keys of :data:`METRIC_KEYS` (docs/scoring.md section 8). The rewards below read those keys and nothing else,
so they work for any environment that provides the contract, not only for ``rtw_drive``.

- **Run** (:func:`run_planning_reward`): the PDM score, ``R_plan = PDMS``.
- **Walk** (:func:`walk_planning_reward`): a gated sum of safety terms and a stepped endpoint reward,
  ``R_plan = I_safe * (sum of safety terms + R_end(d_E))``, with ``I_safe = 1`` only if every gate term is
  positive (by default no at-fault collision, ``nc > 0``, and inside the drivable area, ``dac > 0``). A plan
  that fails the gate gets 0 for the whole planning reward, however close its endpoint is to the human's.
- **Mixed** (:func:`mixed_planning_reward`): a weighted sum of both, for single-stage training
  (ReCogDrive-style, recipe :func:`sb3_rtw.recipes.walk_and_run`).

The total reward a stage uses is ``R = R_aux + lambda_plan * R_plan`` (:class:`TotalReward`), with an
optional user auxiliary reward. Rewards are looked up by name with :func:`get_reward`; users add their own
with :func:`register_reward`. The paper's ablations are named presets (:data:`WALK_PRESETS`):

====================  ======================  =================  =========================================
name                  safety terms            gate terms         stands for
====================  ======================  =================  =========================================
``walk_dac``          DAC                     NC, DAC            ablation: drivable area only
``walk_dac_nc``       NC, DAC                 NC, DAC            the paper's Walk reward (= ``"walk"``)
``walk_dac_nc_ttc``   NC, DAC, TTC            NC, DAC            ablation: time-to-collision added
``walk_released``     NC, DAC                 NC, DAC, TTC       the released implementation's gate
====================  ======================  =================  =========================================
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

#: The metrics contract (docs/scoring.md section 8). Kept in sync with ``rtw_drive.METRIC_KEYS`` by a test:
#: ``sb3_rtw`` does not import ``rtw_drive``.
METRIC_KEYS: tuple[str, ...] = (
    "nc", "dac", "ddc", "tlc", "ep", "ttc", "comfort", "lk", "hc", "ec", "pdms", "epdms",
    "endpoint_l1", "l2_1s", "l2_2s", "l2_3s", "collision_1s", "collision_2s", "collision_3s",
)  # fmt: skip

#: The default Walk safety terms and gate (the paper's DAC + NC).
DEFAULT_SAFETY_TERMS: tuple[str, ...] = ("nc", "dac")
DEFAULT_GATE_TERMS: tuple[str, ...] = ("nc", "dac")

#: The paper's Walk ablations, each a set of keyword arguments of :func:`walk_planning_reward`.
WALK_PRESETS: dict[str, dict[str, tuple[str, ...]]] = {
    "walk_dac": {"safety_terms": ("dac",), "gate_terms": ("nc", "dac")},
    "walk_dac_nc": {"safety_terms": ("nc", "dac"), "gate_terms": ("nc", "dac")},
    "walk_dac_nc_ttc": {"safety_terms": ("nc", "dac", "ttc"), "gate_terms": ("nc", "dac")},
    "walk_released": {"safety_terms": ("nc", "dac"), "gate_terms": ("nc", "dac", "ttc")},
}

RewardFn = Callable[[Mapping[str, Any]], Any]

#: the ``info`` key under which the stage wrappers report the components of a several-reward stage
#: (name -> this step's value); GRPO sums them per episode, logs ``rollout/reward/<name>_mean`` and uses them for
#: ``multi_objective_aggregation="normalize_then_sum"``
REWARD_COMPONENTS_KEY = "reward_components"


def _as_output(value: np.ndarray) -> float | np.ndarray:
    """A 0-d result as a Python float, anything else as an array."""
    value = np.asarray(value, dtype=np.float64)
    return float(value) if value.ndim == 0 else value


def metric(metrics: Mapping[str, Any], key: str) -> np.ndarray:
    """Read one contract key as a float array.

    :param metrics: a metrics mapping (floats or numpy arrays)
    :param key: the key to read
    :return: the value as a float64 array (0-d for a scalar)
    :raises KeyError: naming the key and the contract when the mapping lacks it
    """
    try:
        value = metrics[key]
    except KeyError:
        raise KeyError(
            f"metrics lack the key {key!r} required by the reward: environments must provide the metrics contract "
            f"(docs/scoring.md section 8) keys {', '.join(METRIC_KEYS)} in info['metrics']"
        ) from None
    return np.asarray(value, dtype=np.float64)


def _check_terms(name: str, terms: Iterable[str], allow_empty: bool = False) -> tuple[str, ...]:
    if isinstance(terms, str):
        terms = (terms,)
    terms = tuple(terms)
    if not terms and not allow_empty:
        raise ValueError(f"{name} must name at least one metric key of {METRIC_KEYS}, got ()")
    unknown = [term for term in terms if term not in METRIC_KEYS]
    if unknown:
        raise ValueError(f"{name} must be metric contract keys (docs/scoring.md sec. 8) {METRIC_KEYS}, got unknown {unknown}")
    return terms


def _check_endpoint_params(delta: float, eta: float) -> None:
    if not (isinstance(delta, (int, float, np.number)) and math.isfinite(delta) and delta > 0):
        raise ValueError(f"delta (endpoint step, metres) must be a finite number > 0, got {delta!r}")
    if not (isinstance(eta, (int, float, np.number)) and 0 < eta < 1):
        raise ValueError(f"eta (reward decrement per step) must be in the open interval (0, 1), got {eta!r}")


def endpoint_reward(d_E: float | np.ndarray, delta: float = 10.0, eta: float = 0.2) -> float | np.ndarray:
    """The stepped endpoint reward of the Walk stage.

    ``k = min(K, max(0, floor((d_E - 2 delta) / delta) + 1))``, ``R_end = 1 - eta k``, ``K = floor(1 / eta)``:
    1 for an endpoint within ``2 delta`` of the human's, then ``eta`` less for every further ``delta`` metres,
    never below ``1 - eta K`` (0 for the default ``eta = 0.2``).

    :param d_E: L1 distance(s) between the plan's and the human's last waypoint (docs/scoring.md section 7), >= 0;
        ``inf`` (e.g. an invalid plan) gives the lowest reward
    :param delta: the endpoint step in metres, > 0
    :param eta: the reward decrement per step, in (0, 1)
    :return: the reward, a float for a scalar input, else an array of the input's shape
    """
    _check_endpoint_params(delta, eta)
    d = np.asarray(d_E, dtype=np.float64)
    if np.isnan(d).any():
        raise ValueError("d_E (endpoint_l1) must not be NaN")
    if (d < 0).any():
        raise ValueError(f"d_E (endpoint_l1) is a distance and must be >= 0, got min {d.min()}")
    # a tiny tolerance keeps K = floor(1 / eta) exact for eta such as 0.1 or 0.2 despite rounding
    big_k = math.floor(1.0 / eta + 1e-9)
    with np.errstate(invalid="ignore"):
        k = np.floor((d - 2.0 * delta) / delta) + 1.0
    k = np.clip(k, 0.0, big_k)
    return _as_output(np.maximum(1.0 - eta * k, 0.0))


def run_planning_reward(metrics: Mapping[str, Any]) -> float | np.ndarray:
    """The Run planning reward: the PDM score ``metrics["pdms"]`` in [0, 1].

    :param metrics: a metrics mapping (docs/scoring.md section 8), of floats or of arrays
    """
    return _as_output(metric(metrics, "pdms"))


def safety_gate(metrics: Mapping[str, Any], gate_terms: Iterable[str] = DEFAULT_GATE_TERMS) -> float | np.ndarray:
    """The Walk gate ``I_safe``: 1 where every gate term is > 0, else 0.

    :param metrics: a metrics mapping (docs/scoring.md section 8)
    :param gate_terms: the contract keys that must all be positive (default NC and DAC)
    """
    gate_terms = _check_terms("gate_terms", gate_terms)
    passed = np.ones(np.shape(metric(metrics, gate_terms[0])), dtype=bool)
    for term in gate_terms:
        passed = passed & (metric(metrics, term) > 0)
    return _as_output(passed.astype(np.float64))


def walk_planning_reward(
    metrics: Mapping[str, Any],
    delta: float = 10.0,
    eta: float = 0.2,
    safety_terms: Iterable[str] = DEFAULT_SAFETY_TERMS,
    gate_terms: Iterable[str] = DEFAULT_GATE_TERMS,
) -> float | np.ndarray:
    """The Walk planning reward ``I_safe * (sum of safety terms + R_end(d_E))``.

    With the defaults its range is [0, 3]: NC + DAC + the endpoint reward of ``metrics["endpoint_l1"]``,
    zeroed as a whole when the plan collides (``nc == 0``) or leaves the drivable area (``dac == 0``).

    :param metrics: a metrics mapping (docs/scoring.md section 8), of floats or of arrays
    :param delta: the endpoint step in metres (see :func:`endpoint_reward`)
    :param eta: the endpoint decrement per step (see :func:`endpoint_reward`)
    :param safety_terms: contract keys summed into the reward (the ablations: ``("dac",)``,
        ``("nc", "dac")``, ``("nc", "dac", "ttc")``); may be empty (endpoint reward only)
    :param gate_terms: contract keys that must all be > 0 for any reward (the released implementation
        also requires ``"ttc"``)
    """
    safety_terms = _check_terms("safety_terms", safety_terms, allow_empty=True)
    _check_endpoint_params(delta, eta)
    gate = np.asarray(safety_gate(metrics, gate_terms))
    total = np.asarray(endpoint_reward(metric(metrics, "endpoint_l1"), delta=delta, eta=eta))
    for term in safety_terms:
        total = total + metric(metrics, term)
    return _as_output(gate * total)


def walk_reward_max(safety_terms: Iterable[str] = DEFAULT_SAFETY_TERMS) -> float:
    """Upper bound of :func:`walk_planning_reward` for these safety terms (each term and R_end at most 1)."""
    return float(len(_check_terms("safety_terms", safety_terms, allow_empty=True)) + 1)


def mixed_planning_reward(
    metrics: Mapping[str, Any],
    run_weight: float = 0.5,
    walk_weight: float = 0.5,
    delta: float = 10.0,
    eta: float = 0.2,
    safety_terms: Iterable[str] = DEFAULT_SAFETY_TERMS,
    gate_terms: Iterable[str] = DEFAULT_GATE_TERMS,
) -> float | np.ndarray:
    """The one-stage reward ``run_weight * PDMS + walk_weight * R_walk / R_walk_max``.

    The Walk part is divided by its upper bound (:func:`walk_reward_max`) so that both parts lie in [0, 1];
    with the default weights the mixed reward lies in [0, 1] too. This is the single-stage alternative to
    Run-then-Walk (recipe :func:`sb3_rtw.recipes.walk_and_run`, ReCogDrive-style one-stage training).

    :param metrics: a metrics mapping (docs/scoring.md section 8), of floats or of arrays
    :param run_weight: weight of the PDMS part, >= 0
    :param walk_weight: weight of the normalised Walk part, >= 0
    :param delta: see :func:`walk_planning_reward`
    :param eta: see :func:`walk_planning_reward`
    :param safety_terms: see :func:`walk_planning_reward`
    :param gate_terms: see :func:`walk_planning_reward`
    """
    for name, value in (("run_weight", run_weight), ("walk_weight", walk_weight)):
        if not (isinstance(value, (int, float, np.number)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    safety_terms = _check_terms("safety_terms", safety_terms, allow_empty=True)
    walk = np.asarray(walk_planning_reward(metrics, delta, eta, safety_terms, gate_terms)) / walk_reward_max(safety_terms)
    run = np.asarray(run_planning_reward(metrics))
    return _as_output(run_weight * run + walk_weight * walk)


class TotalReward:
    """The reward of a stage: ``R = R_aux + lambda_plan * R_plan``.

    :param planning: the planning reward, a registered name (``"run"``, ``"walk"``, ``"mixed"``, a preset of
        :data:`WALK_PRESETS` or one added with :func:`register_reward`) or a callable of a metrics mapping
    :param aux: optional auxiliary reward, a callable of the same metrics mapping (it may read keys beyond the
        contract that the user's env provides) or a registered name
    :param lambda_plan: weight of the planning reward
    :param planning_kwargs: keyword arguments of a named planning reward (e.g. ``delta=5.0``)
    """

    def __init__(
        self,
        planning: str | RewardFn = "run",
        aux: str | RewardFn | None = None,
        lambda_plan: float = 1.0,
        **planning_kwargs: Any,
    ) -> None:
        if not (isinstance(lambda_plan, (int, float, np.number)) and math.isfinite(lambda_plan)):
            raise ValueError(f"lambda_plan must be a finite number, got {lambda_plan!r}")
        self.planning = make_reward(planning, **planning_kwargs)
        self.aux = None if aux is None else make_reward(aux)
        self.lambda_plan = float(lambda_plan)
        self.vectorized = bool(getattr(self.planning, "vectorized", False)) and (
            self.aux is None or bool(getattr(self.aux, "vectorized", False))
        )

    @property
    def gate_terms(self) -> tuple[str, ...] | None:
        """The planning reward's safety gate, if it has one (used for ``schedule/safe_support``)."""
        return reward_gate_terms(self.planning)

    def __call__(self, metrics: Mapping[str, Any]) -> float | np.ndarray:
        total = self.lambda_plan * np.asarray(self.planning(metrics), dtype=np.float64)
        if self.aux is not None:
            total = total + np.asarray(self.aux(metrics), dtype=np.float64)
        return _as_output(total)

    def __repr__(self) -> str:
        return f"TotalReward(planning={self.planning!r}, aux={self.aux!r}, lambda_plan={self.lambda_plan})"


def total_reward(
    metrics: Mapping[str, Any],
    planning: str | RewardFn = "run",
    aux: str | RewardFn | None = None,
    lambda_plan: float = 1.0,
    **planning_kwargs: Any,
) -> float | np.ndarray:
    """``R_aux + lambda_plan * R_plan`` for one metrics mapping (see :class:`TotalReward`)."""
    return TotalReward(planning, aux=aux, lambda_plan=lambda_plan, **planning_kwargs)(metrics)


# --------------------------------------------------------------------------------------------------- registry


class _Entry:
    __slots__ = ("fn", "vectorized")

    def __init__(self, fn: RewardFn, vectorized: bool) -> None:
        self.fn = fn
        self.vectorized = vectorized


_REGISTRY: dict[str, _Entry] = {}


def register_reward(name: str, fn: RewardFn, vectorized: bool = False, overwrite: bool = False) -> None:
    """Register a reward under a name that :class:`~sb3_rtw.stages.Stage` and the wrappers accept.

    :param name: the reward's name
    :param fn: a callable of a metrics mapping returning a float (or an array for array-valued metrics)
    :param vectorized: whether ``fn`` works on a mapping of arrays (one entry per plan); the vectorised
        wrappers then score all sub-envs with one call, else one call per sub-env
    :param overwrite: replace an existing entry of that name (built-in names included)
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    if not callable(fn):
        raise ValueError(f"fn must be callable (a function of a metrics mapping), got {fn!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"a reward named {name!r} is already registered; pass overwrite=True to replace it")
    _REGISTRY[name] = _Entry(fn, vectorized)


def reward_names() -> list[str]:
    """The registered reward names."""
    return sorted(_REGISTRY)


def get_reward(name: str, **kwargs: Any) -> RewardFn:
    """The reward registered under ``name``, with keyword arguments bound (e.g. ``get_reward("walk", delta=5)``).

    :raises ValueError: for an unknown name, listing the known ones
    """
    if name not in _REGISTRY:
        raise ValueError(f"unknown reward {name!r}; known rewards: {', '.join(reward_names())}")
    entry = _REGISTRY[name]
    if kwargs:
        try:
            inspect.signature(entry.fn).bind_partial(None, **kwargs)
        except TypeError as error:
            raise ValueError(f"reward {name!r} does not take the arguments {sorted(kwargs)}: {error}") from None
        fn = functools.partial(entry.fn, **kwargs)
    else:
        fn = entry.fn
    if reward_gate_terms(fn) is not None and _is_builtin(fn):
        # validate delta / eta / terms now rather than at the first rollout
        fn({key: 1.0 for key in METRIC_KEYS} | {"endpoint_l1": 0.0})
    return _Named(name, fn, entry.vectorized)


def _is_builtin(fn: Any) -> bool:
    while isinstance(fn, functools.partial):
        fn = fn.func
    return fn in (walk_planning_reward, mixed_planning_reward)


class _Named:
    """A registered reward with its name, its vectorisation flag and (for gated rewards) its gate."""

    def __init__(self, name: str, fn: RewardFn, vectorized: bool) -> None:
        self.name = name
        self.fn = fn
        self.vectorized = vectorized

    @property
    def gate_terms(self) -> tuple[str, ...] | None:
        return reward_gate_terms(self.fn)

    def __call__(self, metrics: Mapping[str, Any]) -> Any:
        return self.fn(metrics)

    def __repr__(self) -> str:
        return f"<reward {self.name!r}: {self.fn!r}>"


class KeyReward:
    """The reward that is one key of the metrics mapping, ``metrics[key]`` (e.g. an env's own ``"speed"``).

    :param key: the metrics key (``make_reward("key:speed")`` builds ``KeyReward("speed")``)
    """

    vectorized = True

    def __init__(self, key: str) -> None:
        if not isinstance(key, str) or not key:
            raise ValueError(f"key must be a non-empty metrics key, got {key!r}")
        self.key = key
        self.name = key

    def __call__(self, metrics: Mapping[str, Any]) -> float | np.ndarray:
        if self.key not in metrics:
            raise KeyError(f"reward 'key:{self.key}': the metrics mapping has no key {self.key!r}; it has {sorted(metrics)}")
        return _as_output(np.asarray(metrics[self.key], dtype=np.float64))

    def __repr__(self) -> str:
        return f"KeyReward({self.key!r})"


class MultiReward:
    """Several named rewards of one stage: called, the weighted sum ``sum_k w_k * R_k``; :meth:`components` gives
    each ``R_k`` (the stage wrappers report them in ``info["reward_components"]``, GRPO logs and, with
    ``multi_objective_aggregation="normalize_then_sum"``, normalises them one by one).

    :param rewards: reward name -> reward (anything :func:`make_reward` takes), or a sequence of rewards, each named
        after its registered name, its key (``"key:speed"`` -> ``"speed"``) or its function's ``__name__``
    :param weights: one weight per reward (a sequence in order, or a mapping by name); None weighs each 1.0
    """

    def __init__(
        self, rewards: Mapping[str, Any] | Sequence[Any], weights: Mapping[str, float] | Sequence[float] | None = None
    ) -> None:
        if isinstance(rewards, Mapping):
            items = list(rewards.items())
        elif isinstance(rewards, Sequence) and not isinstance(rewards, str):
            items = [(_reward_name(reward), reward) for reward in rewards]
        else:
            raise ValueError(f"rewards must be a mapping of names to rewards or a sequence of rewards, got {rewards!r}")
        if not items:
            raise ValueError("rewards must hold at least one reward")
        names = [name for name, _ in items]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            raise ValueError(f"reward names must be unique, got {duplicates} twice; give a mapping of names to rewards")
        self.rewards: dict[str, RewardFn] = {str(name): make_reward(reward) for name, reward in items}
        if weights is None:
            self.weights = dict.fromkeys(self.rewards, 1.0)
        elif isinstance(weights, Mapping):
            unknown = sorted(set(weights) - set(self.rewards))
            if unknown:
                raise ValueError(f"reward_weights name rewards {unknown} that are not among {list(self.rewards)}")
            self.weights = {name: float(weights.get(name, 1.0)) for name in self.rewards}
        else:
            weights = list(weights)
            if len(weights) != len(self.rewards):
                raise ValueError(f"reward_weights must hold one weight per reward ({len(self.rewards)}), got {weights!r}")
            self.weights = {name: float(w) for name, w in zip(self.rewards, weights, strict=True)}
        if not all(math.isfinite(w) for w in self.weights.values()):
            raise ValueError(f"reward_weights must be finite numbers, got {self.weights}")
        self.vectorized = all(bool(getattr(fn, "vectorized", False)) for fn in self.rewards.values())

    @property
    def gate_terms(self) -> tuple[str, ...] | None:
        """The gate of the first gated component (for ``schedule/safe_support``), or None."""
        for fn in self.rewards.values():
            gate = reward_gate_terms(fn)
            if gate is not None:
                return gate
        return None

    def components(self, metrics: Mapping[str, Any]) -> dict[str, Any]:
        """Each reward's value for ``metrics`` (unweighted)."""
        return {name: fn(metrics) for name, fn in self.rewards.items()}

    def combine(self, components: Mapping[str, Any]) -> float | np.ndarray:
        """The weighted sum of component values."""
        total = sum(self.weights[name] * np.asarray(value, dtype=np.float64) for name, value in components.items())
        return _as_output(np.asarray(total, dtype=np.float64))

    def __call__(self, metrics: Mapping[str, Any]) -> float | np.ndarray:
        return self.combine(self.components(metrics))

    def __repr__(self) -> str:
        return f"MultiReward({list(self.rewards)}, weights={self.weights})"


def _reward_name(reward: Any) -> str:
    if isinstance(reward, str):
        return reward[len("key:") :] if reward.startswith("key:") else reward
    name = getattr(reward, "name", None) or getattr(reward, "__name__", None)
    if not isinstance(name, str) or name == "<lambda>":
        raise ValueError(f"cannot name the reward {reward!r}; give the rewards as a mapping of names to rewards")
    return name


def make_reward(reward: Any, **kwargs: Any) -> RewardFn:
    """Resolve a reward: a registered name, ``"key:<metrics key>"`` (:class:`KeyReward`), a callable of a metrics
    mapping, or a list / mapping of several (:class:`MultiReward`). Keyword arguments only apply to names."""
    if isinstance(reward, str) and reward.startswith("key:"):
        if kwargs:
            raise ValueError(f"keyword arguments {sorted(kwargs)} do not apply to the key reward {reward!r}")
        return KeyReward(reward[len("key:") :])
    if isinstance(reward, (Mapping, list, tuple)):
        if kwargs:
            raise ValueError(f"keyword arguments {sorted(kwargs)} do not apply to several rewards; bind them per reward")
        return MultiReward(reward)
    if isinstance(reward, str):
        return get_reward(reward, **kwargs)
    if callable(reward):
        if kwargs:
            raise ValueError(f"keyword arguments {sorted(kwargs)} only apply to a reward given by name, got {reward!r}")
        return reward
    raise ValueError(
        f"reward must be a registered name ({', '.join(reward_names())}), 'key:<metrics key>', a callable or a list / "
        f"mapping of several, got {reward!r}"
    )


def reward_gate_terms(fn: Any) -> tuple[str, ...] | None:
    """The safety gate of a reward (for Walk-style rewards), or None when it has none.

    Recognises :func:`walk_planning_reward`, :func:`mixed_planning_reward` (also through ``functools.partial``
    and the registry) and any callable with a ``gate_terms`` attribute.
    """
    if isinstance(fn, functools.partial):
        base = fn.func
        if base in (walk_planning_reward, mixed_planning_reward):
            gate = fn.keywords.get("gate_terms", DEFAULT_GATE_TERMS)
            return (gate,) if isinstance(gate, str) else tuple(gate)
        return reward_gate_terms(base)
    if fn in (walk_planning_reward, mixed_planning_reward):
        return DEFAULT_GATE_TERMS
    gate = getattr(fn, "gate_terms", None)
    if gate is None:
        return None
    return tuple(gate)


register_reward("run", run_planning_reward, vectorized=True)
register_reward("walk", walk_planning_reward, vectorized=True)
register_reward("mixed", mixed_planning_reward, vectorized=True)
for _name, _kwargs in WALK_PRESETS.items():
    register_reward(_name, functools.partial(walk_planning_reward, **_kwargs), vectorized=True)
del _name, _kwargs

__all__ = [
    "DEFAULT_GATE_TERMS",
    "DEFAULT_SAFETY_TERMS",
    "METRIC_KEYS",
    "REWARD_COMPONENTS_KEY",
    "WALK_PRESETS",
    "KeyReward",
    "MultiReward",
    "TotalReward",
    "endpoint_reward",
    "get_reward",
    "make_reward",
    "metric",
    "mixed_planning_reward",
    "register_reward",
    "reward_gate_terms",
    "reward_names",
    "run_planning_reward",
    "safety_gate",
    "total_reward",
    "walk_planning_reward",
    "walk_reward_max",
]
