"""Group rollout buffer for GRPO: stores raw planner samples, per-token log-probabilities and group advantages.

One rollout holds ``batch_size`` queries x ``group_size`` episodes. Every env step of an episode is one
*sample* of the loss (a one-step scoring env has exactly one sample per episode); the group advantage of the
episode's return applies to every step of that episode.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.common.utils import obs_as_tensor

SCALE_REWARDS = ("group", "batch", "none")


class GroupRolloutBufferSamples(NamedTuple):
    observations: PyTorchObs
    raw: th.Tensor
    old_log_prob: th.Tensor
    ref_log_prob: th.Tensor | None
    advantages: th.Tensor
    episode_ids: th.Tensor
    group_ids: th.Tensor
    #: the reference policy's distribution outputs of the samples (``PlannerPolicy.distribution_outputs``), if kept
    ref_outputs: th.Tensor | None = None


def group_advantages(
    returns: np.ndarray, scale_rewards: str = "group", advantage_eps: float = 1e-4
) -> tuple[np.ndarray, np.ndarray]:
    """Group-relative advantages of episode returns.

    ``"group"``: ``(R - mean_g) / (std_g + eps)``; ``"batch"``: ``(R - mean_g) / (std_batch + eps)``;
    ``"none"``: ``R - mean_g`` (Dr. GRPO). Standard deviations are unbiased (``ddof=1``) as in TRL.
    A group whose returns are all equal gets exactly zero advantages (never NaN).

    :param returns: episode returns of shape ``(n_groups, group_size)``
    :param scale_rewards: one of ``"group"``, ``"batch"``, ``"none"``
    :param advantage_eps: added to the standard deviation
    :return: advantages ``(n_groups, group_size)`` and a boolean mask ``(n_groups,)`` of zero-spread groups
    """
    if scale_rewards not in SCALE_REWARDS:
        raise ValueError(f"scale_rewards must be one of {SCALE_REWARDS}, got {scale_rewards!r}")
    returns = np.asarray(returns, dtype=np.float64)
    if returns.ndim != 2 or returns.shape[1] < 2:
        raise ValueError(f"returns must have shape (n_groups, group_size >= 2), got {returns.shape}")
    zero_std = np.ptp(returns, axis=1) == 0
    centred = returns - returns.mean(axis=1, keepdims=True)
    if scale_rewards == "group":
        advantages = centred / (returns.std(axis=1, ddof=1, keepdims=True) + advantage_eps)
    elif scale_rewards == "batch":
        advantages = centred / (returns.std(ddof=1) + advantage_eps)
    else:
        advantages = centred
    advantages[zero_std] = 0.0
    return advantages, zero_std


def group_spread(returns: np.ndarray) -> np.ndarray:
    """The unbiased standard deviation of each group's returns ``(n_groups,)`` (0 for an all-equal group)."""
    returns = np.asarray(returns, dtype=np.float64)
    spread = returns.std(axis=1, ddof=1)
    spread[np.ptp(returns, axis=1) == 0] = 0.0
    return spread


def multi_objective_advantages(
    components: dict[str, np.ndarray],
    weights: dict[str, float] | None = None,
    scale_rewards: str = "group",
    advantage_eps: float = 1e-4,
) -> np.ndarray:
    """GDPO's advantages of several rewards: normalise each reward within its group, sum with weights, then
    normalise the sum over the batch::

        A_k   = group_advantages(R_k)                     (per reward, ``scale_rewards``, zero for equal groups)
        A_sum = sum_k w_k * A_k
        A     = (A_sum - mean(A_sum)) / (std(A_sum) + eps)   over the whole batch

    :param components: reward name -> returns ``(n_groups, group_size)``
    :param weights: reward name -> weight (1.0 for a name it lacks); None weighs every reward 1.0
    :param scale_rewards: the per-reward scaling of :func:`group_advantages`
    :param advantage_eps: added to the standard deviations
    :return: advantages ``(n_groups, group_size)``; a group with no spread in any reward gets exactly 0
    """
    if not components:
        raise ValueError("components must hold at least one reward (name -> (n_groups, group_size) returns)")
    weights = weights or {}
    total = None
    flat = True
    for name, returns in components.items():
        advantages, zero_std = group_advantages(returns, scale_rewards, advantage_eps)
        flat = flat & zero_std
        weighted = float(weights.get(name, 1.0)) * advantages
        total = weighted if total is None else total + weighted
    assert total is not None
    if total.size > 1:
        total = (total - total.mean()) / (total.std(ddof=1) + advantage_eps)
    total[flat] = 0.0
    return total


class GroupRolloutBuffer:
    """Variable-length buffer of env steps for one GRPO update.

    Steps are appended during collection with :meth:`add`; :meth:`compute_advantages` then broadcasts each
    episode's group advantage to all its steps, and :meth:`get` yields shuffled minibatches.

    :param observation_space: observation space (``Dict`` supported)
    :param raw_shape: shape of one raw planner sample (``policy.raw_shape``)
    :param raw_dtype: torch dtype of raw samples (``policy.raw_dtype``)
    :param n_tokens: per-sample log-probability terms (``policy.n_tokens``)
    :param device: torch device of the yielded tensors
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        raw_shape: tuple[int, ...],
        raw_dtype: th.dtype,
        n_tokens: int,
        device: th.device | str = "cpu",
    ):
        self.observation_space = observation_space
        self.raw_shape = tuple(raw_shape)
        self.raw_dtype = raw_dtype
        self.n_tokens = n_tokens
        self.device = th.device(device)
        self.reset()

    def reset(self) -> None:
        self._obs: list = []
        self._raw: list[th.Tensor] = []
        self._log_prob: list[th.Tensor] = []
        self._episode: list[np.ndarray] = []
        self.observations: PyTorchObs | None = None
        self.raw: th.Tensor | None = None
        self.old_log_prob: th.Tensor | None = None
        self.ref_log_prob: th.Tensor | None = None
        self.ref_outputs: th.Tensor | None = None
        self.advantages: th.Tensor | None = None
        self.episode_ids: th.Tensor | None = None
        self.group_ids: th.Tensor | None = None
        self.size = 0

    def add(
        self, obs: np.ndarray | dict[str, np.ndarray], raw: th.Tensor, log_prob: th.Tensor, episode_ids: np.ndarray
    ) -> None:
        """Append ``k`` steps: observations (numpy, ``k`` rows), raw samples, per-token log-probs ``(k, n_tokens)``."""
        if len(episode_ids) == 0:
            return
        if isinstance(obs, dict):
            self._obs.append({key: np.array(value, copy=True) for key, value in obs.items()})
        else:
            self._obs.append(np.array(obs, copy=True))
        self._raw.append(raw.detach().to(self.device, self.raw_dtype))
        self._log_prob.append(log_prob.detach().to(self.device, th.float32).reshape(len(episode_ids), self.n_tokens))
        self._episode.append(np.asarray(episode_ids, dtype=np.int64))
        self.size += len(episode_ids)

    def finalize(self) -> None:
        """Concatenate the appended steps into tensors."""
        if self.size == 0:
            raise RuntimeError("GroupRolloutBuffer.finalize: no steps were collected")
        if isinstance(self._obs[0], dict):
            obs = {key: np.concatenate([o[key] for o in self._obs]) for key in self._obs[0]}
        else:
            obs = np.concatenate(self._obs)
        self.observations = obs_as_tensor(obs, self.device)
        self.raw = th.cat(self._raw)
        self.old_log_prob = th.cat(self._log_prob)
        self.episode_ids = th.as_tensor(np.concatenate(self._episode), device=self.device)
        self._obs, self._raw, self._log_prob, self._episode = [], [], [], []

    def compute_advantages(self, episode_advantages: np.ndarray, group_size: int) -> None:
        """Give every step the advantage of its episode (``episode_advantages`` flat, indexed by episode id)."""
        assert self.episode_ids is not None, "call finalize() first"
        adv = th.as_tensor(np.asarray(episode_advantages, dtype=np.float32).reshape(-1), device=self.device)
        self.advantages = adv[self.episode_ids]
        self.group_ids = th.div(self.episode_ids, group_size, rounding_mode="floor")

    def keep_groups(self, keep: np.ndarray, group_size: int) -> None:
        """Keep only the steps of the groups where ``keep`` (one bool per group, by episode id // group_size) is
        True, and number the kept episodes 0, 1, ... in their order (call after :meth:`finalize`, before
        :meth:`compute_advantages`); dynamic sampling drops the groups without reward spread this way."""
        assert self.episode_ids is not None, "call finalize() first"
        keep = np.asarray(keep, dtype=bool)
        kept_episodes = np.flatnonzero(np.repeat(keep, group_size))
        new_id = np.full(len(keep) * group_size, -1, dtype=np.int64)
        new_id[kept_episodes] = np.arange(len(kept_episodes))
        episode_ids = self.episode_ids.cpu().numpy()
        rows = np.flatnonzero(new_id[episode_ids] >= 0)
        idx = th.as_tensor(rows, device=self.device)
        if isinstance(self.observations, dict):
            self.observations = {key: value[idx] for key, value in self.observations.items()}
        else:
            self.observations = self.observations[idx]  # type: ignore[index]
        self.raw = self.raw[idx]  # type: ignore[index]
        self.old_log_prob = self.old_log_prob[idx]  # type: ignore[index]
        self.episode_ids = th.as_tensor(new_id[episode_ids[rows]], device=self.device)
        self.size = len(rows)

    def _index(self, idx: th.Tensor) -> GroupRolloutBufferSamples:
        if isinstance(self.observations, dict):
            obs: PyTorchObs = {key: value[idx] for key, value in self.observations.items()}
        else:
            obs = self.observations[idx]  # type: ignore[index]
        assert self.raw is not None and self.old_log_prob is not None and self.advantages is not None
        assert self.episode_ids is not None and self.group_ids is not None
        return GroupRolloutBufferSamples(
            observations=obs,
            raw=self.raw[idx],
            old_log_prob=self.old_log_prob[idx],
            ref_log_prob=None if self.ref_log_prob is None else self.ref_log_prob[idx],
            advantages=self.advantages[idx],
            episode_ids=self.episode_ids[idx],
            group_ids=self.group_ids[idx],
            ref_outputs=None if self.ref_outputs is None else self.ref_outputs[idx],
        )

    def get(
        self, minibatch_size: int | None = None, rng: np.random.Generator | None = None
    ) -> Generator[GroupRolloutBufferSamples]:
        """Yield shuffled minibatches of ``minibatch_size`` steps (the whole buffer when None).

        :param minibatch_size: steps per minibatch (the last one may be smaller)
        :param rng: numpy generator for the shuffle (the model's seeded generator, for reproducibility)
        """
        rng = np.random.default_rng() if rng is None else rng
        perm = th.as_tensor(rng.permutation(self.size), device=self.device)
        size = self.size if minibatch_size is None else minibatch_size
        for start in range(0, self.size, size):
            yield self._index(perm[start : start + size])

    def iterate_in_order(self, chunk_size: int) -> Generator[tuple[slice, GroupRolloutBufferSamples]]:
        """Yield ``(slice, samples)`` chunks in storage order (used to compute reference log-probs)."""
        for start in range(0, self.size, chunk_size):
            sl = slice(start, min(start + chunk_size, self.size))
            yield sl, self._index(th.arange(sl.start, sl.stop, device=self.device))
