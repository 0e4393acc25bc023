"""Policies GRPO trains, all behind the planner-agnostic :class:`PlannerPolicy` interface."""

from sb3_rtw.policies.base import OPTIMIZERS, PlannerPolicy, resolve_optimizer_class
from sb3_rtw.policies.diffusion import DiffusionTrajectoryPolicy
from sb3_rtw.policies.gaussian import CnnPolicy, MultiInputPolicy, RunWalkPolicy
from sb3_rtw.policies.token import TokenTrajectoryPolicy

POLICY_ALIASES: dict[str, type[PlannerPolicy]] = {
    "RunWalkPolicy": RunWalkPolicy,
    "MlpPolicy": RunWalkPolicy,
    "CnnPolicy": CnnPolicy,
    "MultiInputPolicy": MultiInputPolicy,
    "TokenPolicy": TokenTrajectoryPolicy,
    "DiffusionPolicy": DiffusionTrajectoryPolicy,
}

__all__ = [
    "OPTIMIZERS",
    "POLICY_ALIASES",
    "CnnPolicy",
    "DiffusionTrajectoryPolicy",
    "MultiInputPolicy",
    "PlannerPolicy",
    "RunWalkPolicy",
    "TokenTrajectoryPolicy",
    "resolve_optimizer_class",
]
