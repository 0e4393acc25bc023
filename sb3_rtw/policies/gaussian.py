"""RunWalkPolicy: the default actor-only GRPO policy (Gaussian head for Box, categorical head for discrete spaces).

The network is an SB3 features extractor (``FlattenExtractor`` for vectors, ``NatureCNN`` for images,
``CombinedExtractor`` for ``Dict`` observations) followed by an MLP (``net_arch``) and an action head:

- ``Box`` actions: a Gaussian with a state-dependent mean and a learned, state-independent noise scale
  (``log_std_init``). The *raw* sample is the unclipped Gaussian draw; the env action is ``raw`` mapped through
  the optional ``action_scale`` and clipped into the Box. Log-probabilities, ratios and KLs are computed on the
  raw sample, so clipping never biases the policy gradient. The noise is either independent per entry
  (``noise="independent"``, a diagonal Gaussian) or, for trajectory actions ``(n_steps, n_coords)`` such as a
  plan of poses, smooth in time (``noise="smooth"``, the default there): each coordinate's noise is white
  noise integrated ``noise_order`` times over the steps, so that a sampled plan is as smooth as its mean
  (:func:`smooth_noise_basis`). Independent noise on the poses of a plan makes almost every sampled plan
  uncomfortable after tracking, and the group advantage of GRPO then cannot protect comfort.
- ``Discrete`` / ``MultiDiscrete`` / ``MultiBinary`` actions: independent categorical distributions; the
  raw sample is the vector of indices.

The policy has a single "token" per sample (``n_tokens = 1``): all per-token tensors have shape ``(batch, 1)``.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_rtw.policies.base import PlannerPolicy

#: log-std values are clamped into this range so that exp() stays finite and the Gaussian never collapses to a point
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
#: the ``noise`` choices of a ``Box`` head
NOISE_KINDS = ("auto", "independent", "smooth")


def smooth_noise_basis(n_steps: int, order: int) -> th.Tensor:
    """The ``(n_steps, n_steps)`` lower-triangular basis of the smooth noise: ``order`` cumulative sums.

    Column ``j`` is the response of an ``order``-fold integrator to a unit impulse at step ``j`` (for ``order=1``
    the step ``k >= j``, for ``order=2`` the ramp ``max(0, k - j + 1)``): noise ``A @ z`` with white ``z`` is white
    noise integrated ``order`` times over the steps (``order=1``: each step adds a white increment to the
    previous one, white velocity noise; ``order=2``: white acceleration noise). The basis is scaled so that its
    last row has unit norm: with equal scales on ``z`` the noise at the last step has the same standard
    deviation as independent noise would.

    :param n_steps: number of time steps (the plan's poses)
    :param order: number of integrations (>= 1)
    """
    if not isinstance(order, (int, np.integer)) or isinstance(order, bool) or order < 1:
        raise ValueError(f"noise_order must be an integer >= 1, got {order!r}")
    basis = th.eye(n_steps, dtype=th.float64)
    cumsum = th.tril(th.ones(n_steps, n_steps, dtype=th.float64))
    for _ in range(int(order)):
        basis = cumsum @ basis
    return (basis / basis[-1].norm()).float()


class RunWalkPolicy(PlannerPolicy):
    """Actor-only policy for GRPO: features extractor -> MLP -> Gaussian (Box) or categorical (discrete) head.

    :param observation_space: observation space of the env
    :param action_space: action space of the env (``Box``, ``Discrete``, ``MultiDiscrete`` or ``MultiBinary``)
    :param lr_schedule: learning-rate schedule; ``lr_schedule(1)`` is the optimizer's initial learning rate
    :param net_arch: hidden layer sizes of the MLP after the features extractor; a PPO-style
        ``dict(pi=[...], vf=[...])`` is accepted for drop-in use (only ``pi`` is used, GRPO has no critic).
        Default ``[64, 64]`` (``[]`` after ``NatureCNN``, as SB3 does)
    :param activation_fn: activation of the MLP
    :param ortho_init: orthogonal initialisation as in SB3's PPO (gain sqrt(2), 0.01 for the action head)
    :param log_std_init: initial log standard deviation of the Gaussian (in raw units, see ``action_scale``)
    :param action_scale: how the Gaussian's raw units map to env units for ``Box`` actions.
        ``None`` (default): raw units are env units. ``"box"``: raw ``[-1, 1]`` maps linearly onto
        ``[low, high]`` (requires finite bounds; recommended for Boxes with large bounds, such as a plan in
        metres, so that one ``log_std_init`` suits every dimension). A float or an array of the action
        shape: ``action = raw * action_scale``. The action is always clipped into the Box afterwards
    :param features_extractor_class: features extractor; ``None`` picks by observation space
        (``CombinedExtractor`` for ``Dict``, ``NatureCNN`` for images, ``FlattenExtractor`` otherwise)
    :param features_extractor_kwargs: keyword arguments of the features extractor
    :param normalize_images: divide image observations by 255
    :param optimizer_class: optimizer class (``th.optim.Adam`` by default)
    :param optimizer_kwargs: optimizer keyword arguments, excluding the learning rate
        (default ``eps=1e-5`` for Adam, as SB3's ``ActorCriticPolicy``)
    :param noise: the Gaussian's noise for ``Box`` actions. ``"independent"``: a diagonal Gaussian, every entry
        of the action drawn independently. ``"smooth"``: for trajectory actions ``(n_steps, n_coords)`` (time
        first, e.g. a plan of poses), the noise of each coordinate is white noise integrated ``noise_order``
        times over time (:func:`smooth_noise_basis`), so that sampled trajectories are smooth in time; the
        learned ``log_std`` scales the white noise per (step, coordinate). Log-probabilities, entropy and KL
        stay exact (a Gaussian with a lower-triangular scale per coordinate). ``"auto"`` (default):
        ``"smooth"`` for an action Box of two dimensions with at least two time steps, else ``"independent"``
    :param noise_order: integrations of the smooth noise: 1 (default) makes each pose the previous pose's noise plus
        a white increment (white velocity noise), 2 white acceleration noise, 3 white jerk noise. With the noise
        scale SFT fits (:func:`sb3_rtw.sft.fit_noise_scale`), order 1 gives drivable samples on rtw_drive while
        orders 2 and 3 make the scale of the first steps' increments, which the integrations carry to every later
        pose, far too wide (``benchmarks/bench_noise.py``, docs/planners.md)
    """

    #: the resolved noise of a Box head ("independent" or "smooth"); discrete heads are "independent"
    noise_kind: str = "independent"

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        log_std_init: float = 0.0,
        action_scale: str | float | np.ndarray | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        noise: str = "auto",
        noise_order: int = 1,
    ):
        if noise not in NOISE_KINDS:
            raise ValueError(f"noise must be one of {NOISE_KINDS}, got {noise!r}")
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )
        net_arch = self._actor_net_arch(net_arch)
        if net_arch is None:
            net_arch = [] if self.features_extractor_class == NatureCNN else [64, 64]
        self.net_arch = list(net_arch)
        self.activation_fn = activation_fn
        self.ortho_init = ortho_init
        self.log_std_init = log_std_init
        self.action_scale = action_scale
        self.noise = noise
        self.noise_order = noise_order

        self.features_extractor = self.make_features_extractor()
        self.features_dim = self.features_extractor.features_dim
        self.latent_pi = nn.Sequential(*create_mlp(self.features_dim, -1, self.net_arch, activation_fn))
        latent_dim = self.net_arch[-1] if len(self.net_arch) > 0 else self.features_dim

        self._setup_head(latent_dim)
        if ortho_init:
            for module, gain in ((self.features_extractor, np.sqrt(2)), (self.latent_pi, np.sqrt(2)), (self.action_net, 0.01)):
                module.apply(partial(self.init_weights, gain=gain))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    # ------------------------------------------------------------------ setup
    def _setup_head(self, latent_dim: int) -> None:
        space = self.action_space
        if isinstance(space, spaces.Box):
            self.is_continuous = True
            self.action_dim = int(np.prod(space.shape))
            self.raw_shape = tuple(space.shape)
            self.raw_dtype = th.float32
            self.action_net = nn.Linear(latent_dim, self.action_dim)
            self.log_std = nn.Parameter(th.full((self.action_dim,), float(self.log_std_init)), requires_grad=True)
            low = np.asarray(space.low, dtype=np.float64).reshape(-1)
            high = np.asarray(space.high, dtype=np.float64).reshape(-1)
            if self.action_scale is None:
                offset, scale = np.zeros(self.action_dim), np.ones(self.action_dim)
            elif isinstance(self.action_scale, str):
                if self.action_scale != "box":
                    raise ValueError(f"action_scale must be None, 'box', a float or an array, got {self.action_scale!r}")
                if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
                    raise ValueError("action_scale='box' needs an action Box with finite bounds")
                offset, scale = (high + low) / 2.0, (high - low) / 2.0
            else:
                scale = np.broadcast_to(np.asarray(self.action_scale, dtype=np.float64).reshape(-1), (self.action_dim,))
                if np.any(scale <= 0) or not np.all(np.isfinite(scale)):
                    raise ValueError(f"action_scale must be positive and finite, got {self.action_scale!r}")
                offset = np.zeros(self.action_dim)
            self.register_buffer("action_offset", th.as_tensor(offset, dtype=th.float32), persistent=False)
            self.register_buffer("action_mult", th.as_tensor(np.array(scale), dtype=th.float32), persistent=False)
            self.register_buffer("action_low", th.as_tensor(low, dtype=th.float32), persistent=False)
            self.register_buffer("action_high", th.as_tensor(high, dtype=th.float32), persistent=False)
            smooth = self.noise == "smooth" or (self.noise == "auto" and len(space.shape) == 2 and space.shape[0] >= 2)
            if smooth and (len(space.shape) != 2 or space.shape[0] < 2):
                raise ValueError(
                    f"noise='smooth' needs a trajectory action Box of shape (n_steps >= 2, n_coords), got {space.shape}"
                )
            self.noise_kind = "smooth" if smooth else "independent"
            if smooth:
                self.register_buffer("noise_basis", smooth_noise_basis(space.shape[0], self.noise_order), persistent=False)
        elif isinstance(space, (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
            self.is_continuous = False
            if isinstance(space, spaces.Discrete):
                self.action_dims = [int(space.n)]
                self.raw_shape = ()
                self._start = [int(space.start)]
            elif isinstance(space, spaces.MultiDiscrete):
                if space.nvec.ndim != 1:
                    raise ValueError(
                        f"action_space: only 1-d MultiDiscrete spaces are supported, got nvec shape {space.nvec.shape}"
                    )
                self.action_dims = [int(n) for n in space.nvec]
                self.raw_shape = (len(self.action_dims),)
                self._start = [int(s) for s in np.broadcast_to(space.start, space.nvec.shape)]
            else:
                if len(space.shape) != 1:
                    raise ValueError(f"action_space: only 1-d MultiBinary spaces are supported, got shape {space.shape}")
                self.action_dims = [2] * int(space.shape[0])
                self.raw_shape = (len(self.action_dims),)
                self._start = [0] * len(self.action_dims)
            self.raw_dtype = th.long
            self.action_net = nn.Linear(latent_dim, int(sum(self.action_dims)))
            self.register_buffer("action_start", th.as_tensor(self._start, dtype=th.long), persistent=False)
        else:
            raise ValueError(
                "action_space: RunWalkPolicy supports Box, Discrete, MultiDiscrete and MultiBinary, "
                f"got {type(space).__name__}"
            )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                ortho_init=self.ortho_init,
                log_std_init=self.log_std_init,
                action_scale=self.action_scale,
                noise=self.noise,
                noise_order=self.noise_order,
                lr_schedule=self._dummy_schedule,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
            )
        )
        return data

    # ----------------------------------------------------------- distribution
    def distribution(self, obs: PyTorchObs) -> th.distributions.Distribution | list[th.distributions.Categorical]:
        """The action distribution over the raw action.

        - independent noise: a ``Normal`` over the flattened raw action ``(batch, n)``;
        - smooth noise: a ``MultivariateNormal`` per coordinate over time, batch shape ``(batch, n_coords)`` and
          event shape ``(n_steps,)``, with the lower-triangular scale ``noise_basis @ diag(std)`` (see
          :meth:`raw_to_events`);
        - discrete actions: one ``Categorical`` per dimension.
        """
        return self._distribution_of(self._head_output(obs))

    def _distribution_of(self, out: th.Tensor) -> th.distributions.Distribution | list[th.distributions.Categorical]:
        """:meth:`distribution` from the action net's output ``out``."""
        if self.is_continuous:
            std = th.clamp(self.log_std, LOG_STD_MIN, LOG_STD_MAX).exp()
            if self.noise_kind == "smooth":
                n_steps, n_coords = self.raw_shape
                loc = out.reshape(-1, n_steps, n_coords).transpose(1, 2)
                # column j of the basis scaled by the std of (step j, coordinate): (n_coords, n_steps, n_steps)
                scale_tril = self.noise_basis.unsqueeze(0) * std.reshape(n_steps, n_coords).T.unsqueeze(1)
                return th.distributions.MultivariateNormal(loc, scale_tril=scale_tril, validate_args=False)
            return th.distributions.Normal(out, std.expand_as(out), validate_args=False)
        return [
            th.distributions.Categorical(logits=logits, validate_args=False)
            for logits in th.split(out, self.action_dims, dim=1)
        ]

    def raw_to_action(self, raw: th.Tensor) -> th.Tensor:
        """Decode raw samples ``(batch, *raw_shape)`` into env actions (inside the action space)."""
        if self.is_continuous:
            flat = raw.reshape(raw.shape[0], -1) * self.action_mult + self.action_offset
            flat = th.max(th.min(flat, self.action_high), self.action_low)
            return flat.reshape(raw.shape)
        return raw + self.action_start.reshape((1, *self.raw_shape)) if self.raw_shape else raw + self.action_start[0]

    def action_to_raw(self, actions: th.Tensor) -> th.Tensor:
        """Map env actions back to raw units (inverse of :meth:`raw_to_action` inside the Box)."""
        if self.is_continuous:
            flat = (actions.reshape(actions.shape[0], -1).float() - self.action_offset) / self.action_mult
            return flat.reshape((actions.shape[0], *self.raw_shape))
        start = self.action_start.reshape((1, *self.raw_shape)) if self.raw_shape else self.action_start[0]
        return actions.long().reshape((actions.shape[0], *self.raw_shape)) - start

    def _head_output(self, obs: PyTorchObs) -> th.Tensor:
        """The action net's output: the Gaussian's flattened mean, or the concatenated logits."""
        return self.action_net(self.latent_pi(self.extract_features(obs, self.features_extractor)))

    def raw_mean(self, obs: PyTorchObs) -> th.Tensor:
        """The mean ``(batch, *raw_shape)`` of the raw Gaussian (the deterministic raw sample), differentiable."""
        if not self.is_continuous:
            raise TypeError("raw_mean: the policy has a categorical head, whose raw samples are indices")
        out = self._head_output(obs)
        return out.reshape((out.shape[0], *self.raw_shape))

    def raw_to_events(self, raw: th.Tensor) -> th.Tensor:
        """Raw continuous samples ``(batch, *raw_shape)`` as the distribution's events: ``(batch, n)`` for
        independent noise, ``(batch, n_coords, n_steps)`` (one trajectory per coordinate) for smooth noise."""
        if self.noise_kind == "smooth":
            return raw.reshape(raw.shape[0], *self.raw_shape).transpose(1, 2).float()
        return raw.reshape(raw.shape[0], -1).float()

    def events_to_raw(self, events: th.Tensor) -> th.Tensor:
        """Inverse of :meth:`raw_to_events`."""
        if self.noise_kind == "smooth":
            return events.transpose(1, 2).reshape((events.shape[0], *self.raw_shape))
        return events.reshape((events.shape[0], *self.raw_shape))

    def whiten(self, raw: th.Tensor) -> th.Tensor:
        """The white-noise coordinates of continuous raw values ``(batch, *raw_shape)``, flattened like ``log_std``.

        For smooth noise ``solve(noise_basis, raw)`` per coordinate (the raw value's white-noise increments),
        for independent noise the raw values themselves: a sample minus the mean, whitened, has standard
        deviation ``exp(log_std)`` in every entry.
        """
        if self.noise_kind != "smooth":
            return raw.reshape(raw.shape[0], -1).float()
        events = self.raw_to_events(raw)  # (batch, n_coords, n_steps)
        white = th.linalg.solve_triangular(self.noise_basis, events.transpose(1, 2), upper=False)  # (batch, steps, coords)
        return white.reshape(raw.shape[0], -1)

    def _log_prob_of(self, dist: Any, raw: th.Tensor) -> th.Tensor:
        if self.is_continuous:
            return dist.log_prob(self.raw_to_events(raw)).reshape(raw.shape[0], -1).sum(dim=1, keepdim=True)
        idx = raw.reshape(raw.shape[0], -1).long()
        return th.stack([d.log_prob(idx[:, i]) for i, d in enumerate(dist)], dim=1).sum(dim=1, keepdim=True)

    # --------------------------------------------------- PlannerPolicy API
    def sample(self, obs: PyTorchObs, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        dist = self.distribution(obs)
        if self.is_continuous:
            raw = self.events_to_raw(dist.mean if deterministic else dist.sample())
        else:
            idx = [d.probs.argmax(dim=1) if deterministic else d.sample() for d in dist]
            batch = idx[0].shape[0]
            raw = th.stack(idx, dim=1).reshape((batch, *self.raw_shape))
        return raw, self.raw_to_action(raw), self._log_prob_of(dist, raw)

    def log_prob(self, obs: PyTorchObs, raw: th.Tensor) -> th.Tensor:
        return self._log_prob_of(self.distribution(obs), raw)

    def log_prob_and_entropy(self, obs: PyTorchObs, raw: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Per-token log-probabilities ``(batch, 1)`` and per-sample entropy ``(batch,)`` in one forward pass."""
        dist = self.distribution(obs)
        return self._log_prob_of(dist, raw), self._entropy_of(dist)

    def _entropy_of(self, dist: Any) -> th.Tensor:
        if self.is_continuous:
            return dist.entropy().reshape(dist.batch_shape[0], -1).sum(dim=1)
        return th.stack([d.entropy() for d in dist], dim=1).sum(dim=1)

    def kl(self, obs: PyTorchObs, raw: th.Tensor, other: PlannerPolicy) -> th.Tensor:
        self._check_kl_other(other)
        return self._kl_of(self.distribution(obs), other.distribution(obs))  # type: ignore[attr-defined]

    def log_prob_entropy_and_kl(
        self, obs: PyTorchObs, raw: th.Tensor, other: PlannerPolicy, other_outputs: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """:meth:`log_prob_and_entropy` and, without gradient, :meth:`kl` from the same forward pass of the policy (and
        of ``other`` from ``other_outputs``, its :meth:`distribution_outputs`, when given)."""
        self._check_kl_other(other)
        dist = self.distribution(obs)
        log_prob, entropy = self._log_prob_of(dist, raw), self._entropy_of(dist)
        with th.no_grad():
            q = other.distribution(obs) if other_outputs is None else other._distribution_of(other_outputs)  # type: ignore[attr-defined]
            kl = self._kl_of(dist, q)
        return log_prob, entropy, kl

    def distribution_outputs(self, obs: PyTorchObs, raw: th.Tensor) -> th.Tensor:
        """The action net's output ``(batch, n)`` (the Gaussian's flattened mean, or the concatenated logits)."""
        return self._head_output(obs)

    def log_prob_from_outputs(self, outputs: th.Tensor, raw: th.Tensor) -> th.Tensor:
        return self._log_prob_of(self._distribution_of(outputs), raw)

    def _check_kl_other(self, other: PlannerPolicy) -> None:
        same_head = isinstance(other, RunWalkPolicy) and other.is_continuous == self.is_continuous
        if same_head and self.is_continuous:
            same_head = other.noise_kind == self.noise_kind  # type: ignore[attr-defined]
        if not same_head:
            raise TypeError(f"RunWalkPolicy.kl needs another RunWalkPolicy with the same head, got {type(other).__name__}")

    def _kl_of(self, p: Any, q: Any) -> th.Tensor:
        if self.is_continuous:
            return th.distributions.kl_divergence(p, q).reshape(p.batch_shape[0], -1).sum(dim=1, keepdim=True)
        per_dim = [th.distributions.kl_divergence(a, b) for a, b in zip(p, q, strict=True)]
        return th.stack(per_dim, dim=1).sum(dim=1, keepdim=True)

    def entropy(self, obs: PyTorchObs) -> th.Tensor:
        return self._entropy_of(self.distribution(obs))

    def sft_loss(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """Mean negative log-likelihood of the target env actions (mapped to raw units) under the policy.

        For smooth noise the likelihood is that of each entry's marginal Gaussian (a regression of the mean in
        raw units, every entry weighted by its marginal variance), not the joint one: under the joint
        likelihood an error of the first steps (the plan's initial speed or heading) is cheap, because the white
        noise of the first step has the largest spread, although it moves every later pose.
        """
        raw = self.action_to_raw(actions)
        if self.is_continuous and self.noise_kind == "smooth":
            dist = self.distribution(obs)
            marginal = th.distributions.Normal(dist.mean, dist.variance.sqrt(), validate_args=False)
            return -marginal.log_prob(self.raw_to_events(raw)).sum(dim=(1, 2)).mean()
        return -self.log_prob(obs, raw).sum(dim=1).mean()


class CnnPolicy(RunWalkPolicy):
    """:class:`RunWalkPolicy` with SB3's ``NatureCNN`` features extractor (image observations)."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        features_extractor_class: type[BaseFeaturesExtractor] | None = NatureCNN,
        **kwargs: Any,
    ):
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )


class MultiInputPolicy(RunWalkPolicy):
    """:class:`RunWalkPolicy` with SB3's ``CombinedExtractor`` (``Dict`` observations)."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        features_extractor_class: type[BaseFeaturesExtractor] | None = CombinedExtractor,
        **kwargs: Any,
    ):
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )
