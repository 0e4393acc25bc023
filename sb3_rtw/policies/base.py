"""The planner-agnostic policy interface that GRPO, SFT and the stage schedule rely on.

GRPO never looks inside a planner. It only needs, for a batch of observations:

- ``sample(obs)`` -> ``(raw, action, log_prob)``: the planner's raw sample (a Gaussian draw, a token
  sequence, a whole denoising chain), the decoded env action, and the per-token log-probabilities;
- ``log_prob(obs, raw)`` -> per-token log-probabilities of a stored raw sample under the current weights;
- ``kl(obs, raw, other)`` -> the exact per-token KL(self || other) where the distribution allows it;
- ``sft_loss(obs, actions)`` -> the imitation loss of decoded target actions (e.g. human plans).

"Token" is the unit that the GRPO loss types average over: a Gaussian or categorical policy has one
token per sample, a token planner one per emitted token, a diffusion planner one per denoising step.
All per-token tensors have shape ``(batch, n_tokens)``.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs

#: optimizer names accepted wherever an optimizer class is expected (config files, ``Stage(optimizer_class=...)``)
OPTIMIZERS: dict[str, type[th.optim.Optimizer]] = {
    "adam": th.optim.Adam,
    "adamw": th.optim.AdamW,
    "sgd": th.optim.SGD,
    "rmsprop": th.optim.RMSprop,
}


def resolve_optimizer_class(optimizer_class: type[th.optim.Optimizer] | str) -> type[th.optim.Optimizer]:
    """An optimizer class from a class or a name: one of :data:`OPTIMIZERS` (case-insensitive, ``"AdamW"``) or the
    name of a ``torch.optim`` class (``"NAdam"``, ``"torch.optim.NAdam"``).

    :raises ValueError: for a name that is not a ``torch.optim`` optimizer, listing the known names
    """
    if isinstance(optimizer_class, type) and issubclass(optimizer_class, th.optim.Optimizer):
        return optimizer_class
    if isinstance(optimizer_class, str):
        name = optimizer_class.removeprefix("torch.optim.").removeprefix("th.optim.")
        if name.lower() in OPTIMIZERS:
            return OPTIMIZERS[name.lower()]
        found = getattr(th.optim, name, None)
        if isinstance(found, type) and issubclass(found, th.optim.Optimizer):
            return found
    raise ValueError(
        f"optimizer_class must be a torch.optim.Optimizer subclass or one of {sorted(OPTIMIZERS)} (or a torch.optim "
        f"class name), got {optimizer_class!r}"
    )


def default_features_extractor(observation_space: spaces.Space, normalize_images: bool = True) -> type[BaseFeaturesExtractor]:
    """SB3's extractor for an observation space: CombinedExtractor for Dict, NatureCNN for images, else Flatten."""
    if isinstance(observation_space, spaces.Dict):
        return CombinedExtractor
    if is_image_space(observation_space, check_channels=False, normalized_image=not normalize_images):
        return NatureCNN
    return FlattenExtractor


class PlannerPolicy(BasePolicy):
    """Base class of every policy GRPO can train (see the module docstring for the contract).

    Subclasses set :attr:`n_tokens`, :attr:`raw_shape` and :attr:`raw_dtype` in ``__init__``.
    """

    #: number of per-sample log-probability terms (tokens / denoising steps)
    n_tokens: int = 1
    #: shape of one raw sample (without the batch dimension), as stored in the rollout buffer
    raw_shape: tuple[int, ...] = ()
    #: dtype of raw samples in the rollout buffer
    raw_dtype: th.dtype = th.float32

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] | str = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        """Common set-up of the planner heads.

        :param features_extractor_class: None picks :func:`default_features_extractor` for the observation space
        :param optimizer_class: an optimizer class, or its name (:func:`resolve_optimizer_class`: ``"adamw"``)
        :param optimizer_kwargs: None gives Adam ``eps=1e-5``, as SB3's on-policy algorithms use
        """
        optimizer_class = resolve_optimizer_class(optimizer_class)
        if optimizer_kwargs is None:
            optimizer_kwargs = {"eps": 1e-5} if optimizer_class == th.optim.Adam else {}
        if features_extractor_class is None:
            features_extractor_class = default_features_extractor(observation_space, normalize_images)
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )

    @classmethod
    def load(cls, path: str, device: th.device | str = "auto") -> PlannerPolicy:
        """Load a policy saved with ``policy.save(path)`` (SB3's ``BasePolicy.load``).

        A file of another planner head, or a whole model zip, is a ``ValueError`` naming what the file holds and
        what loads it (instead of a ``TypeError`` about a constructor argument).

        :param path: the file written by ``save``
        :param device: the device to load the policy on
        """
        import inspect
        import zipfile

        from stable_baselines3.common.utils import get_device

        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as archive:
                names = set(archive.namelist())
            if {"data", "policy.pth"} <= names:
                raise ValueError(
                    f"{path!r} is a model zip (GRPO.save), not a policy file: load it with GRPO.load(path); "
                    "its policy is GRPO.load(path).policy"
                )
        device = get_device(device)
        saved = th.load(path, map_location=device, weights_only=False)  # gymnasium spaces need full unpickling
        data = saved.get("data") if isinstance(saved, dict) else None
        if not isinstance(data, dict) or "state_dict" not in saved:
            raise ValueError(f"{path!r} is not a policy file saved by {cls.__name__}.save (no 'data' and 'state_dict')")
        from sb3_rtw.policies import DiffusionTrajectoryPolicy, RunWalkPolicy, TokenTrajectoryPolicy

        heads = {
            RunWalkPolicy: ("Gaussian", "RunWalkPolicy"),
            TokenTrajectoryPolicy: ("token", "TokenPolicy"),
            DiffusionTrajectoryPolicy: ("diffusion", "DiffusionPolicy"),
        }
        own = next((head for head in heads if issubclass(cls, head)), cls)

        def takes(head: type) -> bool:
            return set(data) <= set(inspect.signature(head.__init__).parameters)

        if not takes(own):
            holds = next((head for head in heads if head is not own and takes(head)), None)
            if holds is not None:
                kind, alias = heads[holds]
                raise ValueError(
                    f"{path!r} holds the {kind} head ({holds.__name__}, GRPO's {alias!r}): load it with "
                    f"{holds.__name__}.load(path), not {cls.__name__}.load"
                )
            unknown = sorted(set(data) - set(inspect.signature(own.__init__).parameters))
            raise ValueError(
                f"{path!r} was not saved by {cls.__name__}: it holds arguments {cls.__name__} does not take, {unknown}"
            )
        model = cls(**data)
        model.load_state_dict(saved["state_dict"])
        model.to(device)
        return model

    @staticmethod
    def _actor_net_arch(net_arch: list[int] | dict[str, list[int]] | None) -> list[int] | None:
        """Accept a PPO-style ``dict(pi=[...], vf=[...])`` for drop-in use: GRPO has no critic, only ``pi`` is used."""
        if isinstance(net_arch, dict):
            return list(net_arch.get("pi", []))
        return net_arch

    @abstractmethod
    def sample(self, obs: PyTorchObs, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Sample from the planner.

        :param obs: preprocessed observation batch (as from ``obs_to_tensor``)
        :param deterministic: return the planner's mode / deterministic decode instead of a sample
        :return: ``(raw, action, log_prob)``: raw of shape ``(batch, *raw_shape)``, the decoded action of
            shape ``(batch, *action_space.shape)`` (inside the action space), and per-token
            log-probabilities ``(batch, n_tokens)`` of ``raw``
        """

    @abstractmethod
    def log_prob(self, obs: PyTorchObs, raw: th.Tensor) -> th.Tensor:
        """Per-token log-probabilities ``(batch, n_tokens)`` of stored raw samples under the current weights."""

    @abstractmethod
    def kl(self, obs: PyTorchObs, raw: th.Tensor, other: PlannerPolicy) -> th.Tensor:
        """Exact per-token ``KL(self || other)`` ``(batch, n_tokens)``, evaluated along the stored raw samples.

        For autoregressive or chained planners the KL of each token is conditioned on the sample's prefix.
        """

    def entropy(self, obs: PyTorchObs) -> th.Tensor | None:
        """Per-sample entropy ``(batch,)`` where it has a closed form, else None."""
        return None

    def log_prob_and_entropy(self, obs: PyTorchObs, raw: th.Tensor) -> tuple[th.Tensor, th.Tensor | None]:
        """:meth:`log_prob` and :meth:`entropy` together; planners override it to share one forward pass."""
        return self.log_prob(obs, raw), self.entropy(obs)

    def log_prob_entropy_and_kl(
        self, obs: PyTorchObs, raw: th.Tensor, other: PlannerPolicy, other_outputs: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor | None, th.Tensor]:
        """:meth:`log_prob_and_entropy`, and :meth:`kl` to ``other`` computed without gradient (GRPO's update when the
        exact KL is only logged); planners override it to share their forward pass between the two.

        :param other_outputs: ``other.distribution_outputs(obs, raw)`` if already computed (then ``other`` is not run
            again), or None
        :return: ``(log_prob (batch, n_tokens), entropy (batch,) or None, kl (batch, n_tokens))``, the same values as the
            separate calls
        """
        log_prob, entropy = self.log_prob_and_entropy(obs, raw)
        with th.no_grad():
            kl = self.kl(obs, raw, other)
        return log_prob, entropy, kl

    def distribution_outputs(self, obs: PyTorchObs, raw: th.Tensor) -> th.Tensor | None:
        """The network outputs ``(batch, ...)`` that this policy's distribution over ``raw`` is built from, one row per
        sample, or None where the planner does not expose them (then :meth:`log_prob_from_outputs` is not available).

        GRPO keeps the reference policy's outputs from computing the reference log-probabilities, so that the logged
        exact KL needs no second forward pass of the reference.
        """
        return None

    def log_prob_from_outputs(self, outputs: th.Tensor, raw: th.Tensor) -> th.Tensor:
        """:meth:`log_prob` from :meth:`distribution_outputs` computed already (the same values)."""
        raise NotImplementedError(f"{type(self).__name__} does not expose its distribution outputs")

    @abstractmethod
    def sft_loss(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """Scalar imitation loss of target (decoded) actions, e.g. the human plans (used by SFT)."""

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        return self.sample(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        _, action, _ = self.sample(observation, deterministic=deterministic)
        return action
