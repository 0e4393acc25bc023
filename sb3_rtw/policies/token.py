"""TokenTrajectoryPolicy: an autoregressive planner that emits the plan as a sequence of discrete tokens.

The action is read as ``T`` steps of ``D`` coordinates: the first axis of the action Box is time (rtw_drive's
``(8, 3)`` plan is 8 poses of ``x, y, heading``); a 1-D Box is a single step. A small GRU decoder, conditioned
on the features extractor's output, emits one token per coordinate and step, row-major:

    p(tokens | obs) = prod_t p(token_t | token_<t, obs)

as AutoDrive-P3's planner emits trajectory tokens. What a token quantises is set by ``delta_order``:

- ``2`` (default), *acceleration tokens*: the first step's token is the increment from the origin (the current
  pose, 0), every later token the second difference ``p_k - 2 p_{k-1} + p_{k-2}`` of its coordinate (as
  MotionLM's delta-of-delta actions). A one-bin error or a sampling draw then changes one acceleration, so
  the decoded plan stays smooth, and the bins can be fine (4 cm of second difference in ``x`` by default on
  rtw_drive's Box);
- ``1``, *velocity tokens*: every token is the increment ``p_k - p_{k-1}``;
- ``0``, *position tokens* (the only coding of sb3-rtw <= 0.1): every token is the coordinate itself, in uniform
  bins over the action Box; a one-bin error is a jump of the pose.

For ``delta_order >= 1`` plans are tokenised in closed loop: each token quantises what is left of the target
given the already decoded prefix, so quantisation errors do not accumulate (every decoded coordinate is
within half a bin of its target while the bins do not saturate). The decoder's input at every step also
carries the decoded state so far (the latest position and increment of every coordinate), so that it need not
integrate the tokens itself. Each position's output layer gives the logits of a discretised Gaussian over the
(ordered) bins plus a free logit per bin (``logit_head="gaussian"``), or free logits only (``"free"``).

The *raw* sample is the token sequence (``raw_shape = (n_tokens,)``, ``th.long``); the env action is the
decoded plan, clipped into the Box. Each token is one GRPO "token": log-probabilities, ratios, clipping and the
exact categorical KL (``KL(p(. | prefix) || q(. | prefix))`` along the stored prefix, i.e. teacher forcing)
are all per token.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn
from torch.nn import functional as F

from sb3_rtw.policies.base import PlannerPolicy

DELTA_ORDERS = (0, 1, 2)
LOGIT_HEADS = ("gaussian", "free")
#: bounds of the log standard deviation (in bins) of the "gaussian" logit head
LOG_STD_BOUNDS = (-3.0, 6.0)
#: default range of the second-difference tokens, as a fraction of the first step's range (``delta_order=2``)
ACCEL_RANGE_FRACTION = 1.0 / 8.0


def _box_bounds(
    action_space: spaces.Space, low: float | np.ndarray | None, high: float | np.ndarray | None, names: tuple[str, str]
) -> tuple[np.ndarray, np.ndarray]:
    """Flattened per-coordinate ``(low, high)``: the given bounds broadcast to the action shape, or the Box's own."""
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"action_space: only Box action spaces are supported, got {type(action_space).__name__}")
    shape = action_space.shape
    lo = np.broadcast_to(np.asarray(action_space.low if low is None else low, dtype=np.float64), shape).reshape(-1).copy()
    hi = np.broadcast_to(np.asarray(action_space.high if high is None else high, dtype=np.float64), shape).reshape(-1).copy()
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"{names[0]} / {names[1]} must be finite: pass them when the action Box has infinite bounds")
    if np.any(hi <= lo):
        raise ValueError(f"{names[1]} must be larger than {names[0]} in every coordinate")
    return lo, hi


def _steps(shape: tuple[int, ...]) -> tuple[int, int]:
    """``(T, D)``: the first axis is time for 2-D and larger actions; a 1-D action is one step of D coordinates."""
    if len(shape) >= 2:
        return int(shape[0]), int(np.prod(shape[1:]))
    return 1, int(np.prod(shape))


def token_bins(
    action_space: spaces.Box,
    n_bins: int,
    delta_order: int,
    bin_low: float | np.ndarray | None = None,
    bin_high: float | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Lower edge and width ``(n_tokens,)`` of the uniform bins of every token.

    ``delta_order=0``: ``[bin_low, bin_high]`` (default: the Box) of each coordinate. ``delta_order >= 1``:
    ``[bin_low, bin_high]`` is the range of the tokenised increments; by default the first step's range of the
    Box (and every step's, for ``delta_order=1``) and, for the second differences of ``delta_order=2``,
    ``+-ACCEL_RANGE_FRACTION`` times the first step's range. With ``delta_order >= 1`` the bins are shifted by
    less than half a bin so that 0 (no change) is a bin centre.
    """
    if delta_order == 0:
        lo, hi = _box_bounds(action_space, bin_low, bin_high, ("bin_low", "bin_high"))
        return lo, (hi - lo) / n_bins
    n_steps, n_dims = _steps(action_space.shape)
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(
            "action_space must have finite bounds for delta_order >= 1 (decoded plans are clipped into it); "
            "use delta_order=0 with bin_low / bin_high for an unbounded Box"
        )
    box_lo, box_hi = _box_bounds(action_space, None, None, ("action_space.low", "action_space.high"))
    if bin_low is None or bin_high is None:
        first_lo, first_hi = box_lo[:n_dims], box_hi[:n_dims]
        default_lo, default_hi = np.tile(first_lo, n_steps), np.tile(first_hi, n_steps)
        if delta_order == 2 and n_steps > 1:
            half = ACCEL_RANGE_FRACTION * (first_hi - first_lo)
            default_lo[n_dims:], default_hi[n_dims:] = np.tile(-half, n_steps - 1), np.tile(half, n_steps - 1)
        bin_low = default_lo.reshape(action_space.shape) if bin_low is None else bin_low
        bin_high = default_hi.reshape(action_space.shape) if bin_high is None else bin_high
    lo, hi = _box_bounds(action_space, bin_low, bin_high, ("bin_low", "bin_high"))
    width = (hi - lo) / n_bins
    zero = (0.0 - lo) / width - 0.5  # fractional index of 0 among the bin centres
    inside = (lo < 0.0) & (hi > 0.0)
    lo = lo + np.where(inside, (zero - np.round(zero)) * width, 0.0)
    return lo, width


class TokenTrajectoryPolicy(PlannerPolicy):
    """Autoregressive token planner for GRPO: features extractor -> MLP -> GRU decoder over plan tokens.

    :param observation_space: observation space of the env
    :param action_space: ``Box`` action space (e.g. rtw_drive's ``(8, 3)`` plan); its first axis is time
    :param lr_schedule: learning-rate schedule; ``lr_schedule(1)`` is the optimizer's initial learning rate
    :param net_arch: hidden layer sizes of the MLP between the features extractor and the decoder
        (a PPO-style ``dict(pi=[...], vf=[...])`` is accepted; only ``pi`` is used). Default ``[256, 256]``
    :param activation_fn: activation of the MLP
    :param n_bins: number of bins per token (the vocabulary size)
    :param bin_low: lower end of the binned range of every token, a float or an array broadcastable to the action
        shape (for ``delta_order >= 1`` the range of the increments, see :func:`token_bins`); ``None``: the default
    :param bin_high: upper end of the binned range (``None``: the default)
    :param delta_order: what a token quantises: 2 second differences ("accelerations"), 1 increments
        ("velocities"), 0 the coordinates themselves (see the module docstring)
    :param logit_head: how the decoder's output becomes the logits over a token's bins: ``"gaussian"`` the
        logits of a discretised Gaussian over the bin indices (a location and a scale per token) plus a free
        logit per bin, so that the distribution is ordinal and unimodal unless the data say otherwise, and its
        mode moves with the weights as a regression output does; ``"free"`` only a free logit per bin (the
        head of sb3-rtw <= 0.1, for which a small weight change rarely moves the argmax)
    :param hidden_size: GRU hidden size
    :param embed_dim: size of the token, position and state embeddings
    :param label_sigma: width (in bins) of Gaussian soft targets for :meth:`sft_loss`: the cross-entropy
        target of a token is ``exp(-(k - k*)^2 / (2 label_sigma^2))`` normalised over the bins ``k``; ``0``
        (default) uses one-hot targets. A soft target is a floor on the SFT policy's spread (each token's
        distribution ends up at least ``label_sigma`` bins wide) and that spread is the sampling noise GRPO
        starts from; with acceleration tokens it integrates into the plan (see docs/planners.md)
    :param temperature: the policy's distribution over each token is ``softmax(logits / temperature)``; sampling,
        log-probabilities, KL and entropy all use it, while :meth:`sft_loss` fits the untempered logits
    :param features_extractor_class: features extractor; ``None`` picks by observation space
        (``CombinedExtractor`` for ``Dict``, ``NatureCNN`` for images, ``FlattenExtractor`` otherwise)
    :param features_extractor_kwargs: keyword arguments of the features extractor
    :param normalize_images: divide image observations by 255
    :param optimizer_class: optimizer class (``th.optim.Adam`` by default)
    :param optimizer_kwargs: optimizer keyword arguments, excluding the learning rate
        (default ``eps=1e-5`` for Adam)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        n_bins: int = 128,
        bin_low: float | np.ndarray | None = None,
        bin_high: float | np.ndarray | None = None,
        delta_order: int = 2,
        logit_head: str = "gaussian",
        hidden_size: int = 128,
        embed_dim: int = 32,
        label_sigma: float = 0.0,
        temperature: float = 1.0,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )
        if int(n_bins) < 2:
            raise ValueError(f"n_bins must be an integer >= 2, got {n_bins!r}")
        if delta_order not in DELTA_ORDERS:
            raise ValueError(f"delta_order must be one of {DELTA_ORDERS}, got {delta_order!r}")
        if logit_head not in LOGIT_HEADS:
            raise ValueError(f"logit_head must be one of {LOGIT_HEADS}, got {logit_head!r}")
        for name, value in (("hidden_size", hidden_size), ("embed_dim", embed_dim)):
            if int(value) < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature!r}")
        if not label_sigma >= 0:
            raise ValueError(f"label_sigma must be >= 0 (0: one-hot targets), got {label_sigma!r}")
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"action_space: only Box action spaces are supported, got {type(action_space).__name__}")
        net_arch = self._actor_net_arch(net_arch)
        self.net_arch = [256, 256] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.n_bins = int(n_bins)
        self.bin_low, self.bin_high = bin_low, bin_high
        self.hidden_size, self.embed_dim = int(hidden_size), int(embed_dim)
        self.label_sigma = float(label_sigma)
        self.temperature = float(temperature)
        self.n_steps, self.n_dims = _steps(action_space.shape)
        self.n_tokens = self.n_steps * self.n_dims
        self.raw_shape = (self.n_tokens,)
        self.raw_dtype = th.long
        self.delta_order = int(delta_order)
        self.logit_head = logit_head
        self._build_bins()

        self.features_extractor = self.make_features_extractor()
        self.features_dim = self.features_extractor.features_dim
        self.latent_pi = nn.Sequential(*create_mlp(self.features_dim, -1, self.net_arch, activation_fn))
        latent_dim = self.net_arch[-1] if len(self.net_arch) > 0 else self.features_dim
        # decoder: h_0 from the context; input at step t = [embedding of token t-1 (or BOS) + position t (+ the
        # decoded state), context]. A token's embedding is a table entry per (position, bin) (bin k of x means
        # something else than bin k of a heading) plus a linear embedding of its value in [-1, 1], so that
        # neighbouring bins start out alike
        self.init_hidden = nn.Sequential(nn.Linear(latent_dim, self.hidden_size), nn.Tanh())
        self.context_proj = nn.Linear(latent_dim, self.embed_dim)
        self.token_embedding = nn.Embedding(self.n_tokens * self.n_bins + 1, self.embed_dim)
        self.value_embedding = nn.Linear(1, self.embed_dim)
        self.position_embedding = nn.Embedding(self.n_tokens, self.embed_dim)
        if self.delta_order > 0:
            # the latest decoded position and increment of every coordinate, normalised
            self.state_embedding = nn.Linear(2 * self.n_dims, self.embed_dim)
        self.decoder = nn.GRU(2 * self.embed_dim, self.hidden_size, batch_first=True)
        self._build_logit_head()
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _build_logit_head(self) -> None:
        """One output layer per position (bin k of x means something else than bin k of a heading), nn.Linear's init.

        ``"free"``: a logit per bin. ``"gaussian"``: a location, a log-scale and a free logit per bin, for the logits
        of a discretised Gaussian over the bin indices plus the free logits (see :meth:`_logits_from_head`).
        """
        bound = 1.0 / math.sqrt(self.hidden_size)
        n_out = self.n_bins if self.logit_head == "free" else 2 + self.n_bins
        self.head_weight = nn.Parameter(th.empty(self.n_tokens, self.hidden_size, n_out).uniform_(-bound, bound))
        bias = th.zeros(self.n_tokens, n_out)
        if self.logit_head != "free":
            bias[:, 1] = math.log(self.n_bins / 4.0)  # a broad start: a standard deviation of a quarter of the bins
        self.head_bias = nn.Parameter(bias)

    def _logits_from_head(self, head_out: th.Tensor) -> th.Tensor:
        """Untempered logits ``(..., n_bins)`` from the head's output ``(..., n_out)``.

        ``"gaussian"``: ``logit_k = -(k - mu)^2 / (2 sigma^2)`` with ``mu = (u + 1) n_bins / 2 - 1/2`` (``u = 0`` is
        the middle of the range) and ``sigma = exp(log_sigma)`` bins, ``log_sigma`` clamped to :data:`LOG_STD_BOUNDS`.
        The free logits (``head_out[..., 2:]``) are added. The mode moves with the weights as a regression output
        does, and the distribution over the ordered bins is unimodal unless the free logits make it otherwise.
        """
        if self.logit_head == "free":
            return head_out
        mu = (head_out[..., :1] + 1.0) * (0.5 * self.n_bins) - 0.5
        log_sigma = head_out[..., 1:2].clamp(*LOG_STD_BOUNDS)
        logits = -0.5 * ((self.bin_index - mu) * th.exp(-log_sigma)) ** 2
        return logits + head_out[..., 2:]

    def _build_bins(self) -> None:
        """(Re)build the non-persistent bin buffers for :attr:`delta_order` (they are not saved with the weights)."""
        box = self.action_space
        assert isinstance(box, spaces.Box)
        low, width = token_bins(box, self.n_bins, self.delta_order, self.bin_low, self.bin_high)
        centres = low[:, None] + (np.arange(self.n_bins)[None, :] + 0.5) * width[:, None]
        box_low = np.asarray(box.low, dtype=np.float64).reshape(-1)
        box_high = np.asarray(box.high, dtype=np.float64).reshape(-1)
        if self.delta_order == 0:
            centres = np.clip(centres, box_low[:, None], box_high[:, None])  # decoded actions stay inside the Box
        # normalisation of the decoded state fed to the decoder: positions by the Box of their step, increments
        # by the range of the first step's tokens
        first = slice(0, self.n_dims)
        inc_half = np.tile(0.5 * width[first] * self.n_bins, self.n_steps)
        device = self.head_bias.device if hasattr(self, "head_bias") else th.device("cpu")
        buffers = dict(
            bin_lo=low,
            bin_width=width,
            bin_centres=centres,
            box_low=box_low,
            box_high=box_high,
            pos_mid=0.5 * (box_low + box_high),
            pos_half=0.5 * (box_high - box_low),
            inc_half=inc_half,
        )
        for name, value in buffers.items():
            self.register_buffer(name, th.as_tensor(value, dtype=th.float32, device=device), persistent=False)
        self.register_buffer("positions", th.arange(self.n_tokens, device=device), persistent=False)
        self.register_buffer("bin_index", th.arange(self.n_bins, dtype=th.float32, device=device), persistent=False)
        # latest[t, d]: flat index + 1 of the last token of coordinate d before token t (0: none yet)
        t = np.arange(self.n_tokens)[:, None]
        d = np.arange(self.n_dims)[None, :]
        last = t - 1 - np.mod(t - 1 - d, self.n_dims)
        self.register_buffer("latest_index", th.as_tensor(np.maximum(last, -1) + 1, device=device), persistent=False)

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any) -> None:
        """Weights saved before ``delta_order`` existed (position tokens, no state embedding) load as ``delta_order=0``.

        Such a model was saved without ``delta_order`` and ``logit_head`` in its keyword arguments, so it is rebuilt
        with the current defaults; its state dict has no ``state_embedding`` entry, which identifies it. The policy
        is then switched to position tokens and free logits (what it was trained with), so that it keeps its
        behaviour, and its optimizer is rebuilt on the new parameters (SB3 loads the saved optimizer state next).
        """
        legacy = (
            self.delta_order > 0 and f"{prefix}head_bias" in state_dict and f"{prefix}state_embedding.weight" not in state_dict
        )
        if legacy:
            self.delta_order, self.logit_head = 0, "free"
            del self.state_embedding
            device = self.token_embedding.weight.device
            self._build_bins()
            self._build_logit_head()
            self.to(device)
            optimizer = getattr(self, "optimizer", None)
            if optimizer is not None:
                lr = optimizer.param_groups[0]["lr"]
                self.optimizer = self.optimizer_class(self.parameters(), lr=lr, **self.optimizer_kwargs)  # type: ignore[call-arg]
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                n_bins=self.n_bins,
                bin_low=self.bin_low,
                bin_high=self.bin_high,
                delta_order=self.delta_order,
                logit_head=self.logit_head,
                hidden_size=self.hidden_size,
                embed_dim=self.embed_dim,
                label_sigma=self.label_sigma,
                temperature=self.temperature,
                lr_schedule=self._dummy_schedule,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
            )
        )
        return data

    # ------------------------------------------------------------ tokens
    def _quantise(self, value: th.Tensor, index: slice | int) -> tuple[th.Tensor, th.Tensor]:
        """Bins (clamped to the vocabulary) and bin centres of the quantities ``value`` of tokens ``index``."""
        idx = th.floor((value - self.bin_lo[index]) / self.bin_width[index]).clamp(0, self.n_bins - 1)
        return idx.long(), self.bin_lo[index] + (idx + 0.5) * self.bin_width[index]

    def tokenize(self, actions: th.Tensor) -> th.Tensor:
        """Tokens ``(batch, n_tokens)`` of env actions ``(batch, *action_shape)`` (out-of-range values clamp).

        Position tokens are the bins of the coordinates; increment tokens are found in closed loop, step by step,
        each quantising the target's increment from the decoded (not the exact) previous step.
        """
        batch = actions.shape[0]
        flat = actions.reshape(batch, -1).to(self.bin_lo.dtype)
        if self.delta_order == 0:
            return self._quantise(flat, slice(None))[0]
        target = flat.reshape(batch, self.n_steps, self.n_dims)
        pos = th.zeros(batch, self.n_dims, dtype=flat.dtype, device=flat.device)
        inc = th.zeros_like(pos)
        tokens = []
        for k in range(self.n_steps):
            index = slice(k * self.n_dims, (k + 1) * self.n_dims)
            wanted = target[:, k] - pos if self.delta_order == 1 or k == 0 else target[:, k] - pos - inc
            idx, value = self._quantise(wanted, index)
            inc = value if self.delta_order == 1 or k == 0 else inc + value
            pos = pos + inc
            tokens.append(idx)
        return th.cat(tokens, dim=1)

    def _decode(self, tokens: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Decoded positions and increments ``(batch, n_tokens)`` of tokens ``(batch, n_tokens)`` (not clipped)."""
        batch = tokens.shape[0]
        values = self.bin_centres.expand(batch, -1, -1).gather(2, tokens.long().unsqueeze(-1)).squeeze(-1)
        if self.delta_order == 0:
            return values, th.zeros_like(values)
        values = values.reshape(batch, self.n_steps, self.n_dims)
        inc = values if self.delta_order == 1 else th.cumsum(values, dim=1)
        pos = th.cumsum(inc, dim=1)
        return pos.reshape(batch, -1), inc.reshape(batch, -1)

    def detokenize(self, tokens: th.Tensor) -> th.Tensor:
        """Env actions ``(batch, *action_shape)`` of tokens ``(batch, n_tokens)``, inside the Box."""
        pos = self._decode(tokens)[0]
        if self.delta_order > 0:
            pos = th.clamp(pos, self.box_low, self.box_high)
        return pos.reshape((tokens.shape[0], *self.action_space.shape))

    def _state_features(self, pos: th.Tensor, inc: th.Tensor) -> th.Tensor:
        """Decoder state inputs ``(batch, n_tokens, 2 D)`` from decoded positions and increments ``(batch, n_tokens)``:
        before token ``t``, the normalised latest position and increment of every coordinate (0 before its first)."""
        norm_pos = (pos - self.pos_mid) / self.pos_half
        norm_inc = inc / self.inc_half
        pad = th.zeros_like(pos[:, :1])
        norm_pos, norm_inc = th.cat([pad, norm_pos], dim=1), th.cat([pad, norm_inc], dim=1)
        index = self.latest_index.reshape(1, -1).expand(pos.shape[0], -1)
        feats = [x.gather(1, index).reshape(pos.shape[0], self.n_tokens, self.n_dims) for x in (norm_pos, norm_inc)]
        return th.cat(feats, dim=-1)

    # ----------------------------------------------------------- decoder
    def _context(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        latent = self.latent_pi(self.extract_features(obs, self.features_extractor))
        return self.context_proj(latent), self.init_hidden(latent).unsqueeze(0)

    def _inputs(
        self, context: th.Tensor, prev: th.Tensor | None, position: th.Tensor, state: th.Tensor | None = None
    ) -> th.Tensor:
        """Decoder inputs for predicting the tokens at ``position`` ``(batch, T)`` after the tokens ``prev``
        ``(batch, T)`` at ``position - 1`` (``None``: the first step, after BOS), with the decoded ``state``
        ``(batch, T, 2 D)`` before them (increment tokens only)."""
        if prev is None:
            index = th.full_like(position, self.n_tokens * self.n_bins)
            value = th.zeros(position.shape, device=position.device)
        else:
            index = prev.long() + (position - 1) * self.n_bins
            value = (prev.float() + 0.5) * (2.0 / self.n_bins) - 1.0
        tok = self.token_embedding(index) + self.value_embedding(value.unsqueeze(-1)) + self.position_embedding(position)
        if self.delta_order > 0:
            assert state is not None
            tok = tok + self.state_embedding(state)
        return th.cat([tok, context.unsqueeze(1).expand(-1, tok.shape[1], -1)], dim=-1)

    def _teacher_forced_logits(self, obs: PyTorchObs, tokens: th.Tensor) -> th.Tensor:
        """Logits ``(batch, n_tokens, n_bins)`` of every token given the stored prefix (teacher forcing)."""
        context, h0 = self._context(obs)
        batch = tokens.shape[0]
        state = self._state_features(*self._decode(tokens)) if self.delta_order > 0 else None
        first_state, rest_state = (None, None) if state is None else (state[:, :1], state[:, 1:])
        first = self._inputs(context, None, self.positions[:1].expand(batch, 1), first_state)
        rest = self._inputs(context, tokens[:, :-1], self.positions[1:].expand(batch, -1), rest_state)
        inputs = th.cat([first, rest], dim=1)
        out, _ = self.decoder(inputs, h0)
        return self._logits_from_head(th.einsum("bth,thk->btk", out, self.head_weight) + self.head_bias)

    def logits(self, obs: PyTorchObs, tokens: th.Tensor) -> th.Tensor:
        """The policy's per-token logits ``(batch, n_tokens, n_bins)`` (tempered), given the prefixes of ``tokens``."""
        return self._teacher_forced_logits(obs, tokens) / self.temperature

    # --------------------------------------------------- PlannerPolicy API
    def sample(self, obs: PyTorchObs, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        context, hidden = self._context(obs)
        batch = context.shape[0]
        prev = None
        tokens, log_probs = [], []
        # the decoded state, computed exactly as _decode / _state_features compute it for teacher forcing
        pos = inc = norm = None
        if self.delta_order > 0:
            pos = th.zeros(batch, self.n_tokens, device=context.device)
            inc = th.zeros_like(pos)
            norm = th.zeros(batch, 2, self.n_tokens + 1, device=context.device)  # column 0: before any token
        for t in range(self.n_tokens):
            position = self.positions[t : t + 1].expand(batch, 1)
            state = None
            if norm is not None:
                state = norm[:, :, self.latest_index[t]].reshape(batch, 1, 2 * self.n_dims)
            out, hidden = self.decoder(self._inputs(context, prev, position, state), hidden)
            logits = self._logits_from_head(out[:, 0] @ self.head_weight[t] + self.head_bias[t])
            logp = F.log_softmax(logits / self.temperature, dim=-1)
            if deterministic:
                token = logp.argmax(dim=-1)
            else:
                token = th.multinomial(logp.exp(), 1).squeeze(-1)
            tokens.append(token)
            log_probs.append(logp.gather(1, token.unsqueeze(-1)).squeeze(-1))
            prev = token.unsqueeze(-1)
            if norm is not None:
                value = self.bin_centres[t].gather(0, token)
                before = t - self.n_dims
                step_inc = value if self.delta_order == 1 or before < 0 else inc[:, before] + value
                step_pos = step_inc if before < 0 else pos[:, before] + step_inc
                inc[:, t], pos[:, t] = step_inc, step_pos
                norm[:, 0, t + 1] = (step_pos - self.pos_mid[t]) / self.pos_half[t]
                norm[:, 1, t + 1] = step_inc / self.inc_half[t]
        raw = th.stack(tokens, dim=1)
        return raw, self.detokenize(raw), th.stack(log_probs, dim=1)

    def log_prob(self, obs: PyTorchObs, raw: th.Tensor) -> th.Tensor:
        logp = F.log_softmax(self.logits(obs, raw), dim=-1)
        return logp.gather(2, raw.long().unsqueeze(-1)).squeeze(-1)

    def log_prob_and_entropy(self, obs: PyTorchObs, raw: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Per-token log-probabilities ``(batch, n_tokens)`` of ``raw`` and the per-sample entropy ``(batch,)``.

        The entropy is the sum of the per-token entropies along ``raw``'s prefixes: by the chain rule its
        expectation over samples is the entropy of the whole sequence.
        """
        logp = F.log_softmax(self.logits(obs, raw), dim=-1)
        entropy = -(logp.exp() * logp).sum(dim=-1).sum(dim=1)
        return logp.gather(2, raw.long().unsqueeze(-1)).squeeze(-1), entropy

    def kl(self, obs: PyTorchObs, raw: th.Tensor, other: PlannerPolicy) -> th.Tensor:
        self._check_kl_other(other)
        logp = F.log_softmax(self.logits(obs, raw), dim=-1)
        logq = F.log_softmax(other.logits(obs, raw), dim=-1)  # type: ignore[attr-defined]
        return (logp.exp() * (logp - logq)).sum(dim=-1)

    def log_prob_entropy_and_kl(
        self, obs: PyTorchObs, raw: th.Tensor, other: PlannerPolicy, other_outputs: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """:meth:`log_prob_and_entropy` and, without gradient, :meth:`kl` from the same forward pass of the policy."""
        self._check_kl_other(other)
        logp = F.log_softmax(self.logits(obs, raw), dim=-1)
        entropy = -(logp.exp() * logp).sum(dim=-1).sum(dim=1)
        with th.no_grad():
            logq = F.log_softmax(other.logits(obs, raw), dim=-1)  # type: ignore[attr-defined]
            kl = (logp.exp() * (logp - logq)).sum(dim=-1)
        return logp.gather(2, raw.long().unsqueeze(-1)).squeeze(-1), entropy, kl

    def _check_kl_other(self, other: PlannerPolicy) -> None:
        same = isinstance(other, TokenTrajectoryPolicy) and (other.n_tokens, other.n_bins, other.delta_order) == (
            self.n_tokens,
            self.n_bins,
            self.delta_order,
        )
        if not same:
            name = type(other).__name__
            raise TypeError(
                f"TokenTrajectoryPolicy.kl needs another TokenTrajectoryPolicy with the same tokens and bins, got {name}"
            )

    def entropy(self, obs: PyTorchObs) -> th.Tensor:
        """Sum of per-token entropies along a fresh sample (an unbiased estimate of the sequence entropy)."""
        with th.no_grad():
            raw, _, _ = self.sample(obs)
        return self.log_prob_and_entropy(obs, raw)[1]

    def sft_loss(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """Cross-entropy of the tokenised target actions (e.g. human plans), teacher-forced on their own tokens.

        Averaged over tokens and batch; the targets are one-hot or Gaussian-smoothed over neighbouring bins
        (``label_sigma``).
        """
        tokens = self.tokenize(actions)
        logp = F.log_softmax(self._teacher_forced_logits(obs, tokens), dim=-1)
        if self.label_sigma == 0:
            return F.nll_loss(logp.reshape(-1, self.n_bins), tokens.reshape(-1))
        bins = th.arange(self.n_bins, device=tokens.device, dtype=logp.dtype)
        target = -0.5 * ((bins - tokens.unsqueeze(-1).to(logp.dtype)) / self.label_sigma) ** 2
        target = F.softmax(target, dim=-1)
        return -(target * logp).sum(dim=-1).mean()
