"""Ready-made stage schedules for :class:`~sb3_rtw.schedule.StageScheduleCallback`.

Each recipe returns the list of :class:`~sb3_rtw.stages.Stage` s of one training schedule of the paper:

=====================  ====================================================================================
recipe                 what it stands for
=====================  ====================================================================================
``run_then_walk``      the paper's method: Run (PDMS reward, KL to the SFT policy), then Walk (gated safety +
                       endpoint reward, KL re-anchored to the Run checkpoint, fresh optimizer). The defaults,
                       3 Run + 2 Walk epochs, are its AutoDrive-P3 setting; ``run_epochs=5, walk_epochs=1``
                       (with ``run_learning_rate=1e-4, walk_learning_rate=1e-6, lr_schedule="cosine"``) its
                       ReCogDrive one.
``only_run``           the Run-only ablation: PDMS-reward GRPO from SFT (the usual RL fine-tuning baseline).
``only_walk``          the Walk-only ablation: the gated endpoint reward straight from SFT.
``walk_then_run``      safety first, as AutoDrive-P3's original schedule: Walk, then Run. Our reading: the paper
                       gives no formula for its Walk phase; here Walk runs in sub-stages whose endpoint step
                       ``delta`` is relaxed from one to the next (tight to loose).
``walk_and_run``       one stage with both rewards at once, as ReCogDrive's single-stage training. Our reading:
                       the paper gives no formula for the mixture; here it is ``w_run * PDMS + w_walk * R_walk /
                       max R_walk`` (:func:`sb3_rtw.rewards.mixed_planning_reward`).
=====================  ====================================================================================

Lengths are in epochs (passes over the env's query seeds), or in env steps with ``*_timesteps=`` (an env without
query seeds); learning rates and KL weights default to the model's own (None). The rewards default to the paper's
(PDMS for Run, the gated endpoint reward for Walk); ``run_reward=`` / ``walk_reward=`` take the user's own for any
env (a callable of its ``info["metrics"]``, ``"key:<metrics key>"``, or a list / mapping of several with
``*_reward_weights=``), docs/run_then_walk.md has an example. Look recipes up by name with :func:`get_recipe`
(the CLI's ``--recipe``).
:func:`release_grpo_kwargs` gives the GRPO settings of the paper's released training code.
"""

from __future__ import annotations

import inspect
import itertools
from collections.abc import Callable, Sequence
from typing import Any

from sb3_rtw.rewards import WALK_PRESETS
from sb3_rtw.stages import Stage

#: the Walk rewards that take the endpoint step ``delta`` and decrement ``eta``
_ENDPOINT_REWARDS = ("walk", *WALK_PRESETS)


def _length(epochs: float | None, timesteps: int | None) -> tuple[float | None, int | None]:
    """A stage's length: ``timesteps`` when given (the epochs are then not used), else ``epochs``."""
    return (None, int(timesteps)) if timesteps is not None else (epochs, None)


def _run_stage(
    epochs: float | None,
    learning_rate: float | None,
    beta: float | None,
    lr_schedule: str,
    reanchor: bool = True,
    reset_optimizer: bool = False,
    reward: Any = "run",
    timesteps: int | None = None,
    reward_weights: Any = None,
) -> Stage:
    """The Run stage: the PDMS reward (or the user's)."""
    epochs, timesteps = _length(epochs, timesteps)
    return Stage(
        "run",
        reward,
        epochs=epochs,
        timesteps=timesteps,
        reward_weights=reward_weights,
        learning_rate=learning_rate,
        lr_schedule=lr_schedule,
        beta=beta,
        reanchor=reanchor,
        reset_optimizer=reset_optimizer,
    )


def _walk_stage(
    name: str,
    walk_reward: Any,
    epochs: float | None,
    learning_rate: float | None,
    beta: float | None,
    lr_schedule: str,
    delta: float,
    eta: float,
    reanchor: bool = True,
    reset_optimizer: bool = False,
    timesteps: int | None = None,
    reward_weights: Any = None,
) -> Stage:
    """A Walk stage: the gated endpoint reward ``walk_reward`` with endpoint step ``delta`` and decrement ``eta``
    (or the user's reward, to which ``delta`` and ``eta`` do not apply)."""
    epochs, timesteps = _length(epochs, timesteps)
    endpoint = isinstance(walk_reward, str) and walk_reward in _ENDPOINT_REWARDS
    return Stage(
        name,
        walk_reward,
        epochs=epochs,
        timesteps=timesteps,
        learning_rate=learning_rate,
        lr_schedule=lr_schedule,
        beta=beta,
        reanchor=reanchor,
        reward_kwargs={"delta": delta, "eta": eta} if endpoint else None,
        reward_weights=reward_weights,
        reset_optimizer=reset_optimizer,
    )


def run_then_walk(
    run_epochs: float = 3,
    walk_epochs: float = 2,
    delta: float = 10.0,
    eta: float = 0.2,
    walk_reward: Any = "walk",
    run_learning_rate: float | None = None,
    walk_learning_rate: float | None = None,
    run_beta: float | None = None,
    walk_beta: float | None = None,
    lr_schedule: str = "constant",
    reanchor: bool = True,
    reset_optimizer: bool = True,
    run_reward: Any = "run",
    run_timesteps: int | None = None,
    walk_timesteps: int | None = None,
    run_reward_weights: Any = None,
    walk_reward_weights: Any = None,
) -> list[Stage]:
    """Run, then Walk: the paper's schedule.

    Run optimises PDMS with the SFT policy as KL reference; Walk optimises the gated reward
    ``I_safe * (NC + DAC + R_end)`` with the Run checkpoint as KL reference (re-anchored at the switch) and a
    fresh optimizer, as the paper's release restarts training from the merged Run checkpoint for Walk.
    3 + 2 epochs is the paper's AutoDrive-P3 setting; 5 + 1 with Run at learning rate 1e-4, Walk at 1e-6 and a
    cosine decay within each stage its ReCogDrive setting (configs/recogdrive.yaml).

    :param run_epochs: Run length in epochs
    :param walk_epochs: Walk length in epochs
    :param delta: Walk endpoint step in metres
    :param eta: Walk endpoint decrement per step
    :param walk_reward: the Walk reward: ``"walk"`` or an ablation preset (``"walk_dac"``, ``"walk_dac_nc_ttc"``,
        ``"walk_released"``, see :data:`sb3_rtw.rewards.WALK_PRESETS`), which take ``delta`` and ``eta``; or the
        user's own: anything :class:`~sb3_rtw.stages.Stage` takes (a callable of the env's ``info["metrics"]``,
        ``"key:<metrics key>"``, a list / mapping of several)
    :param run_learning_rate: Run's learning rate (None: the model's)
    :param walk_learning_rate: Walk's learning rate (None: the model's)
    :param run_beta: Run's KL weight (None: the model's)
    :param walk_beta: Walk's KL weight (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"`` within each stage
    :param reanchor: anchor Walk's KL reference to the Run checkpoint (the paper); False keeps the SFT policy
        as Walk's reference (the KL ablation)
    :param reset_optimizer: start Walk with a fresh optimizer (the release); False carries Run's moments over
    :param run_reward: the Run reward: ``"run"`` (PDMS) or the user's own, as ``walk_reward``
    :param run_timesteps: Run's length in env steps instead of ``run_epochs`` (for an env without query seeds)
    :param walk_timesteps: Walk's length in env steps instead of ``walk_epochs``
    :param run_reward_weights: with several Run rewards, their weights (a list or a mapping by name)
    :param walk_reward_weights: with several Walk rewards, their weights
    """
    return [
        _run_stage(
            run_epochs,
            run_learning_rate,
            run_beta,
            lr_schedule,
            reward=run_reward,
            timesteps=run_timesteps,
            reward_weights=run_reward_weights,
        ),
        _walk_stage(
            "walk",
            walk_reward,
            walk_epochs,
            walk_learning_rate,
            walk_beta,
            lr_schedule,
            delta,
            eta,
            reanchor=reanchor,
            reset_optimizer=reset_optimizer,
            timesteps=walk_timesteps,
            reward_weights=walk_reward_weights,
        ),
    ]


def only_run(
    epochs: float = 3,
    learning_rate: float | None = None,
    beta: float | None = None,
    lr_schedule: str = "constant",
    run_reward: Any = "run",
    timesteps: int | None = None,
) -> list[Stage]:
    """Run only: PDMS-reward GRPO from the SFT checkpoint (the Run-only ablation / common RL baseline).

    :param epochs: length in epochs
    :param learning_rate: learning rate (None: the model's)
    :param beta: KL weight (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"``
    :param run_reward: ``"run"`` (PDMS) or the user's own reward (see :func:`run_then_walk`)
    :param timesteps: length in env steps instead of ``epochs``
    """
    return [_run_stage(epochs, learning_rate, beta, lr_schedule, reward=run_reward, timesteps=timesteps)]


def only_walk(
    epochs: float = 2,
    delta: float = 10.0,
    eta: float = 0.2,
    walk_reward: Any = "walk",
    learning_rate: float | None = None,
    beta: float | None = None,
    lr_schedule: str = "constant",
    timesteps: int | None = None,
) -> list[Stage]:
    """Walk only: the gated endpoint-and-safety reward straight from SFT (the Walk-only ablation).

    :param epochs: length in epochs
    :param delta: endpoint step in metres
    :param eta: endpoint decrement per step
    :param walk_reward: ``"walk"`` or an ablation preset
    :param learning_rate: learning rate (None: the model's)
    :param beta: KL weight (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"``
    :param timesteps: length in env steps instead of ``epochs``
    """
    return [_walk_stage("walk", walk_reward, epochs, learning_rate, beta, lr_schedule, delta, eta, timesteps=timesteps)]


def walk_then_run(
    walk_epochs: float | Sequence[float] = 1,
    run_epochs: float = 3,
    deltas: Sequence[float] = (2.5, 5.0, 10.0),
    eta: float = 0.2,
    walk_reward: str = "walk",
    reanchor_substages: bool = False,
    walk_learning_rate: float | None = None,
    run_learning_rate: float | None = None,
    walk_beta: float | None = None,
    run_beta: float | None = None,
    lr_schedule: str = "constant",
    reanchor: bool = True,
    reset_optimizer: bool = True,
    run_reward: Any = "run",
    walk_timesteps: int | Sequence[int] | None = None,
    run_timesteps: int | None = None,
) -> list[Stage]:
    """Safety first: Walk with a tight endpoint step relaxed over sub-stages, then Run (AutoDrive-P3's original).

    Sub-stage ``walk_i`` uses the endpoint step ``deltas[i]``: a small ``delta`` rewards only endpoints very
    close to the human's, a larger one relaxes that. The sub-stages form one Walk phase: by default they keep
    the reference of the first one (``reanchor_substages=False``) and its optimizer; Run is re-anchored to the
    end of Walk and starts with a fresh optimizer, mirroring :func:`run_then_walk`.

    The relaxing endpoint schedule is our reading of the paper's Walk-then-Run: the paper names the order of the
    phases but gives no formula for how its Walk phase is shaped; ``deltas=(10.0,)`` is a single Walk stage with
    the paper's endpoint step.

    :param walk_epochs: epochs per Walk sub-stage (one number for all, or one per delta)
    :param run_epochs: Run length in epochs
    :param deltas: the endpoint steps of the Walk sub-stages, in order (increasing: tight to relaxed)
    :param eta: Walk endpoint decrement per step
    :param walk_reward: ``"walk"`` or an ablation preset
    :param reanchor_substages: re-anchor the KL reference at every Walk sub-stage too
    :param walk_learning_rate: Walk's learning rate (None: the model's)
    :param run_learning_rate: Run's learning rate (None: the model's)
    :param walk_beta: Walk's KL weight (None: the model's)
    :param run_beta: Run's KL weight (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"`` within each stage
    :param reanchor: anchor Run's KL reference to the end of Walk; False keeps the SFT policy as reference
    :param reset_optimizer: start Run with a fresh optimizer
    :param run_reward: Run's reward: ``"run"`` (PDMS), a registered name, ``"key:<metrics key>"`` or a callable
    :param walk_timesteps: env steps per Walk sub-stage instead of ``walk_epochs`` (one number for all, or one per
        delta; for an env without query seeds)
    :param run_timesteps: Run's length in env steps instead of ``run_epochs``
    """
    deltas = list(deltas)
    if not deltas:
        raise ValueError("deltas must hold at least one endpoint step, got ()")
    if any(later < earlier for earlier, later in itertools.pairwise(deltas)):
        raise ValueError(f"deltas must not decrease (the endpoint step is relaxed, tight to loose), got {deltas}")
    if isinstance(walk_epochs, Sequence):
        epochs = list(walk_epochs)
        if len(epochs) != len(deltas):
            raise ValueError(f"walk_epochs must be one number or one per delta ({len(deltas)}), got {walk_epochs!r}")
    else:
        epochs = [walk_epochs] * len(deltas)
    if isinstance(walk_timesteps, Sequence):
        steps = list(walk_timesteps)
        if len(steps) != len(deltas):
            raise ValueError(f"walk_timesteps must be one number or one per delta ({len(deltas)}), got {walk_timesteps!r}")
    else:
        steps = [walk_timesteps] * len(deltas)
    stages = [
        _walk_stage(
            f"walk_{i + 1}",
            walk_reward,
            stage_epochs,
            walk_learning_rate,
            walk_beta,
            lr_schedule,
            delta,
            eta,
            reanchor_substages,
            timesteps=stage_steps,
        )
        for i, (delta, stage_epochs, stage_steps) in enumerate(zip(deltas, epochs, steps, strict=True))
    ]
    stages.append(
        _run_stage(
            run_epochs, run_learning_rate, run_beta, lr_schedule, reanchor, reset_optimizer, reward=run_reward,
            timesteps=run_timesteps,
        )
    )  # fmt: skip
    return stages


def walk_and_run(
    epochs: float = 5,
    run_weight: float = 0.5,
    walk_weight: float = 0.5,
    delta: float = 10.0,
    eta: float = 0.2,
    learning_rate: float | None = None,
    beta: float | None = None,
    lr_schedule: str = "constant",
    walk_reward: str = "walk",
    timesteps: int | None = None,
) -> list[Stage]:
    """One stage with the mixed reward ``run_weight * PDMS + walk_weight * R_walk / R_walk_max`` (ReCogDrive's).

    The mixture is our reading of the paper's Walk-and-Run: the paper trains on both rewards at once but gives
    no formula; here both parts are scaled to [0, 1] and weighted (:func:`sb3_rtw.rewards.mixed_planning_reward`).

    :param epochs: length in epochs
    :param run_weight: weight of PDMS
    :param walk_weight: weight of the normalised Walk reward
    :param delta: Walk endpoint step in metres
    :param eta: Walk endpoint decrement per step
    :param learning_rate: learning rate (None: the model's)
    :param beta: KL weight (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"``
    :param walk_reward: the Walk part's safety terms and gate: ``"walk"`` or an ablation preset of
        :data:`sb3_rtw.rewards.WALK_PRESETS`
    :param timesteps: length in env steps instead of ``epochs``
    """
    if walk_reward != "walk" and walk_reward not in WALK_PRESETS:
        raise ValueError(f"walk_reward must be 'walk' or one of {sorted(WALK_PRESETS)}, got {walk_reward!r}")
    terms = dict(WALK_PRESETS.get(walk_reward, {}))
    epochs, timesteps = _length(epochs, timesteps)
    return [
        Stage(
            "walk_and_run",
            "mixed",
            epochs=epochs,
            timesteps=timesteps,
            learning_rate=learning_rate,
            lr_schedule=lr_schedule,
            beta=beta,
            reward_kwargs={"run_weight": run_weight, "walk_weight": walk_weight, "delta": delta, "eta": eta, **terms},
        )
    ]


def walk_and_run_alternating(
    epochs: float = 5,
    period: float = 1.0,
    delta: float = 10.0,
    eta: float = 0.2,
    walk_reward: str = "walk",
    learning_rate: float | None = None,
    beta: float | None = None,
    lr_schedule: str = "constant",
    run_first: bool = True,
) -> list[Stage]:
    """Walk-and-Run as one training run whose reward alternates: Run and Walk stages of ``period`` epochs in turn.

    Both objectives train the planner throughout, but each rollout is scored by one of them, so each reward gets
    its own group-normalised advantage (a mixed reward instead is dominated by whichever part varies more within a
    group; :func:`walk_and_run` is our other reading). Unlike Run-then-Walk it keeps one KL reference (the starting
    checkpoint: no re-anchoring) and one optimizer, as a single-stage run does. With ``epochs=5`` and ``period=1``
    the stages are Run, Walk, Run, Walk, Run: Run-then-Walk's 3 + 2 epochs, interleaved.

    :param epochs: the total length in epochs (the last stage is shortened to fit)
    :param period: the length of each stage in epochs
    :param delta: Walk endpoint step in metres
    :param eta: Walk endpoint decrement per step
    :param walk_reward: ``"walk"`` or an ablation preset of :data:`sb3_rtw.rewards.WALK_PRESETS`
    :param learning_rate: learning rate of every stage (None: the model's)
    :param beta: KL weight of every stage (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"`` (within each stage)
    :param run_first: start with Run (else with Walk)
    :return: stages ``run_1``, ``walk_1``, ``run_2``, ...
    """
    for name, value in (("epochs", epochs), ("period", period)):
        if not (isinstance(value, (int, float)) and value > 0 and value != float("inf")):
            raise ValueError(f"{name} must be a positive number, got {value!r}")
    stages: list[Stage] = []
    left, count = float(epochs), {"run": 0, "walk": 0}
    while left > 1e-9:
        length = min(float(period), left)
        kind = ("run", "walk")[(len(stages) + (0 if run_first else 1)) % 2]
        count[kind] += 1
        name = f"{kind}_{count[kind]}"
        if kind == "run":
            stages.append(
                Stage(
                    name, "run", epochs=length, learning_rate=learning_rate, lr_schedule=lr_schedule, beta=beta, reanchor=False
                )
            )
        else:
            stages.append(_walk_stage(name, walk_reward, length, learning_rate, beta, lr_schedule, delta, eta, reanchor=False))
        left -= length
    return stages


def release_grpo_kwargs(learning_rate: float = 1e-6, weight_decay: float = 1e-2) -> dict[str, Any]:
    """The GRPO keyword arguments of the paper's released training (AutoDrive-P3 with Run-then-Walk, EasyR1).

    The release (``rl/examples/AutoDrive/config.yaml`` of ``haha-yuki-haha/AutoDrive-P3_with_Run-then-walk``)
    rolls out 128 queries x 8 samples and uses them for 4 optimizer steps of 32 queries each (one pass), with a
    KL penalty of weight 1e-3 (EasyR1's ``low_var_kl``, the k3 estimator), clipping 0.2 below and 0.3 above,
    token-mean loss aggregation, gradient-norm clipping at 1 and AdamW (betas 0.9 / 0.999, weight decay 1e-2) at a
    constant learning rate of 1e-6 for a 3B vision-language model. Every difference that remains is listed in
    docs/run_then_walk.md.

    :param learning_rate: the learning rate (the release's 1e-6, for its 3B model; on rtw_drive it is also the rate
        of ``configs/<recipe>.yaml`` and ``sb3-rtw recipes``, docs/run_then_walk.md)
    :param weight_decay: AdamW's weight decay
    :return: keyword arguments of :class:`sb3_rtw.GRPO` (``policy_kwargs`` holds the optimizer)
    """
    return {
        "group_size": 8,
        "batch_size": 128,
        "minibatch_size": 32 * 8,
        "n_epochs": 1,
        "learning_rate": learning_rate,
        "beta": 1e-3,
        "kl_estimator": "k3",
        "clip_range": 0.2,
        "clip_range_high": 0.3,
        "loss_type": "bnpo",
        "max_grad_norm": 1.0,
        "policy_kwargs": {
            "optimizer_class": "adamw",
            "optimizer_kwargs": {"betas": (0.9, 0.999), "weight_decay": weight_decay},
        },
    }


#: The recipes by name (the CLI's ``--recipe``).
RECIPES: dict[str, Callable[..., list[Stage]]] = {
    "run_then_walk": run_then_walk,
    "only_run": only_run,
    "only_walk": only_walk,
    "walk_then_run": walk_then_run,
    "walk_and_run": walk_and_run,
    "walk_and_run_alternating": walk_and_run_alternating,
}


def get_recipe(name: str, **kwargs: Any) -> list[Stage]:
    """The stages of the recipe ``name`` built with ``kwargs`` (e.g. ``get_recipe("run_then_walk", run_epochs=5)``).

    :raises ValueError: for an unknown name (listing the known ones) or arguments the recipe does not take
    """
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; known recipes: {', '.join(RECIPES)}")
    recipe = RECIPES[name]
    try:
        inspect.signature(recipe).bind(**kwargs)
    except TypeError as error:
        raise ValueError(f"recipe {name!r} does not take these arguments: {error}") from None
    return recipe(**kwargs)


__all__ = [
    "RECIPES",
    "get_recipe",
    "only_run",
    "only_walk",
    "release_grpo_kwargs",
    "run_then_walk",
    "walk_and_run",
    "walk_and_run_alternating",
    "walk_then_run",
]
