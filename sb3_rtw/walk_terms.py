"""Whether Walk's terms are alive: endpoint and gate activity of a rollout, as pure functions of the metrics contract.

Walk's reward ``I_safe * (NC + DAC + R_end(d_E))`` teaches through a term only where that term *varies within a
group*: GRPO's advantage is the reward minus its group mean, so a term that is the same for every plan of a group
adds nothing. On a planner whose sampled endpoints all lie within ``2 delta`` of the human's (``k = 0``: ``R_end =
1`` for every plan), the endpoint term is a constant and Walk trains on the gate and the safety terms alone.

:func:`walk_term_activity` measures this on one rollout's per-group metrics (``model.last_group_metrics``, arrays
of shape ``(n_groups, group_size)`` holding the metrics contract keys, docs/scoring.md section 8):

- ``endpoint_active``: the share of plans with ``k >= 1`` (``R_end < 1``, the endpoint term binds);
- ``endpoint_varies``: the share of groups in which ``R_end`` is not the same for every plan;
- ``gate_varies``: the share of groups in which the gate ``I_safe`` is not the same for every plan.

:class:`WalkTermMonitor` logs them per rollout (``rollout/walk_endpoint_active``, ``rollout/walk_endpoint_varies``,
``rollout/walk_gate_varies``; :class:`~sb3_rtw.schedule.StageScheduleCallback` uses one) and warns once per stage
whose reward has an endpoint term when ``R_end`` stayed constant within every group over the whole stage. A stage
without an endpoint term (Run) is measured at the endpoint step of the schedule's nearest Walk-style stage (what
that stage will see), and never warns.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_rtw.rewards import (
    DEFAULT_GATE_TERMS,
    endpoint_reward,
    mixed_planning_reward,
    reward_gate_terms,
    walk_planning_reward,
)

#: the log keys, by :func:`walk_term_activity` key
LOG_KEYS = {
    "endpoint_active": "rollout/walk_endpoint_active",
    "endpoint_varies": "rollout/walk_endpoint_varies",
    "gate_varies": "rollout/walk_gate_varies",
}


def _varies(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per group (row): whether the valid entries take more than one value (a group with < 2 valid entries: no)."""
    high = np.where(valid, values, -np.inf).max(axis=1)
    low = np.where(valid, values, np.inf).min(axis=1)
    return (valid.sum(axis=1) >= 2) & (high > low)


def walk_term_activity(
    group_metrics: Mapping[str, Any],
    delta: float = 10.0,
    eta: float = 0.2,
    gate_terms: Sequence[str] = DEFAULT_GATE_TERMS,
) -> dict[str, float]:
    """The endpoint and gate activity of one rollout (see the module docstring).

    :param group_metrics: per-group metrics, each an array of shape ``(n_groups, group_size)`` (NaN where a plan
        lacks the key: such plans are left out); needs ``endpoint_l1`` and the ``gate_terms`` keys
    :param delta: the endpoint step in metres
    :param eta: the endpoint decrement per step
    :param gate_terms: the gate's contract keys
    :return: ``endpoint_active``, ``endpoint_varies``, ``gate_varies`` (shares in [0, 1]; NaN where no plan or
        group has the keys)
    :raises KeyError: naming the missing key when ``endpoint_l1`` or a gate term is absent
    """
    for key in ("endpoint_l1", *gate_terms):
        if key not in group_metrics:
            raise KeyError(f"walk_term_activity needs the metrics contract key {key!r} (docs/scoring.md section 8)")
    d = np.atleast_2d(np.asarray(group_metrics["endpoint_l1"], dtype=np.float64))
    valid = ~np.isnan(d)
    r_end = np.asarray(endpoint_reward(np.where(valid, d, 0.0), delta=delta, eta=eta), dtype=np.float64).reshape(d.shape)
    gate = np.ones(d.shape, dtype=bool)
    gate_valid = np.ones(d.shape, dtype=bool)
    for key in gate_terms:
        value = np.atleast_2d(np.asarray(group_metrics[key], dtype=np.float64))
        gate_valid &= ~np.isnan(value)
        gate &= np.nan_to_num(value, nan=0.0) > 0
    nan = float("nan")
    return {
        "endpoint_active": float((r_end < 1.0)[valid].mean()) if valid.any() else nan,
        "endpoint_varies": float(_varies(r_end, valid).mean()) if d.size else nan,
        "gate_varies": float(_varies(gate.astype(np.float64), gate_valid).mean()) if d.size else nan,
    }


def reward_endpoint_params(reward: Any) -> tuple[float, float] | None:
    """``(delta, eta)`` of a reward with Walk's endpoint term, or None for one without (Run's PDMS, most callables).

    Recognises :func:`~sb3_rtw.rewards.walk_planning_reward` and :func:`~sb3_rtw.rewards.mixed_planning_reward`
    (bare, through ``functools.partial``, the reward registry and :class:`~sb3_rtw.rewards.TotalReward`) and any
    callable with an ``endpoint_params`` attribute ``(delta, eta)``.
    """
    keywords: dict[str, Any] = {}
    fn = reward
    for _ in range(16):  # unwrap the registry's named rewards, TotalReward and partials
        if isinstance(fn, functools.partial):
            keywords = {**fn.keywords, **keywords}
            fn = fn.func
        elif hasattr(fn, "planning") and callable(fn.planning):
            fn = fn.planning
        elif hasattr(fn, "fn") and callable(fn.fn) and hasattr(fn, "vectorized"):
            fn = fn.fn
        else:
            break
    if fn is walk_planning_reward or fn is mixed_planning_reward:
        if fn is mixed_planning_reward and float(keywords.get("walk_weight", 0.5)) == 0.0:
            return None
        return float(keywords.get("delta", 10.0)), float(keywords.get("eta", 0.2))
    params = getattr(fn, "endpoint_params", None)
    return None if params is None else (float(params[0]), float(params[1]))


class WalkTermMonitor:
    """Logs :func:`walk_term_activity` per rollout of a schedule and warns once per stage when ``R_end`` is dead.

    :param stages: the schedule's :class:`~sb3_rtw.stages.Stage` s (their ``reward_fn`` says which have an
        endpoint term, with which ``delta`` and ``eta``, and their gate)
    """

    def __init__(self, stages: Sequence[Any]) -> None:
        own = [reward_endpoint_params(getattr(stage, "reward_fn", None)) for stage in stages]
        gates = [reward_gate_terms(getattr(stage, "reward_fn", None)) for stage in stages]
        self.has_endpoint = [params is not None for params in own]
        self.names = [str(getattr(stage, "name", i)) for i, stage in enumerate(stages)]
        self.params: list[tuple[float, float] | None] = []
        self.gates: list[tuple[str, ...]] = []
        for i in range(len(stages)):
            order = [*range(i, len(stages)), *range(i - 1, -1, -1)]  # this stage, the later ones, the earlier ones
            self.params.append(next((own[j] for j in order if own[j] is not None), None))
            self.gates.append(next((gates[j] for j in order if gates[j] is not None), DEFAULT_GATE_TERMS))
        #: per stage index: rollouts seen, rollouts in which R_end varied in some group, plans with k >= 1 / plans
        self.stats: dict[int, dict[str, float]] = {}
        self.warned: set[int] = set()
        self._current: int | None = None
        self._seen: Any = None

    def on_rollout_end(self, stage_index: int, group_metrics: Mapping[str, Any] | None, logger: Any = None) -> None:
        """Measure one rollout of stage ``stage_index`` (a rollout already seen is skipped) and log it.

        :param stage_index: the stage the rollout belongs to
        :param group_metrics: ``model.last_group_metrics``
        :param logger: an SB3 logger (``record(key, value)``), or None
        """
        if stage_index != self._current:
            self.finish()
            self._current = stage_index
        params = self.params[stage_index] if 0 <= stage_index < len(self.params) else None
        if params is None or not group_metrics or group_metrics is self._seen:
            return
        self._seen = group_metrics
        try:
            activity = walk_term_activity(group_metrics, *params, gate_terms=self.gates[stage_index])
        except KeyError:  # an env without the metrics contract: nothing to measure
            return
        if logger is not None:
            for key, log_key in LOG_KEYS.items():
                if np.isfinite(activity[key]):
                    logger.record(log_key, activity[key])
        stats = self.stats.setdefault(stage_index, {"rollouts": 0, "varied": 0, "active": 0.0})
        stats["rollouts"] += 1
        stats["varied"] += int(activity["endpoint_varies"] > 0)
        stats["active"] += 0.0 if np.isnan(activity["endpoint_active"]) else activity["endpoint_active"]

    def finish(self) -> None:
        """Close the current stage: warn (once per stage) when its reward's ``R_end`` varied in no group at all."""
        index = self._current
        if index is None or index in self.warned or not self.has_endpoint[index]:
            return
        stats = self.stats.get(index)
        if not stats or stats["rollouts"] == 0 or stats["varied"] > 0:
            return
        self.warned.add(index)
        delta, eta = self.params[index]  # type: ignore[misc]
        warnings.warn(
            f"stage {self.names[index]!r}: the Walk endpoint term R_end (delta={delta:g} m, eta={eta:g}) was the same "
            f"for every plan of every group over {stats['rollouts']} rollouts (plans with k >= 1: "
            f"{100 * stats['active'] / stats['rollouts']:.1f} %), so its advantage was zero and the stage trained on "
            f"the gate and the safety terms alone; a smaller delta (endpoints within 2 * delta of the human's get "
            "R_end = 1) makes it bind (docs/run_then_walk.md)",
            stacklevel=2,
        )


__all__ = ["LOG_KEYS", "WalkTermMonitor", "reward_endpoint_params", "walk_term_activity"]
