"""Ready-made stage schedules for :class:`~sb3_rtw.schedule.StageScheduleCallback`.

Each recipe returns the list of :class:`~sb3_rtw.stages.Stage` s of one training schedule of the paper:

=====================  ====================================================================================
recipe                 what it stands for
=====================  ====================================================================================
``run_then_walk``      the paper's method: Run (PDMS reward, KL to the SFT policy), then Walk (gated safety +
                       endpoint reward, KL re-anchored to the Run checkpoint). The defaults, 3 Run + 2 Walk
                       epochs, are its AutoDrive-P3 setting; ``run_epochs=5, walk_epochs=1`` its ReCogDrive one.
``only_run``           the Run-only ablation: PDMS-reward GRPO from SFT (the usual RL fine-tuning baseline).
``only_walk``          the Walk-only ablation: the gated endpoint reward straight from SFT.
``walk_then_run``      safety first, as AutoDrive-P3's original schedule: Walk sub-stages with a tight
                       endpoint step ``delta`` that is relaxed from one sub-stage to the next, then Run.
``walk_and_run``       one stage with the mixed reward (PDMS + normalised Walk reward), as ReCogDrive's
                       single-stage training.
=====================  ====================================================================================

Lengths are in epochs (passes over the env's query seeds), learning rates and KL weights default to the
model's own (None). Look recipes up by name with :func:`get_recipe` (the CLI's ``--recipe``).
"""

from __future__ import annotations

import inspect
import itertools
from collections.abc import Callable, Sequence
from typing import Any

from sb3_rtw.stages import Stage


def _run_stage(epochs: float, learning_rate: float | None, beta: float | None, lr_schedule: str) -> Stage:
    """The Run stage: the PDMS reward."""
    return Stage("run", "run", epochs=epochs, learning_rate=learning_rate, lr_schedule=lr_schedule, beta=beta)


def _walk_stage(
    name: str,
    walk_reward: str,
    epochs: float,
    learning_rate: float | None,
    beta: float | None,
    lr_schedule: str,
    delta: float,
    eta: float,
    reanchor: bool = True,
) -> Stage:
    """A Walk stage: the gated endpoint reward ``walk_reward`` with endpoint step ``delta`` and decrement ``eta``."""
    return Stage(
        name,
        walk_reward,
        epochs=epochs,
        learning_rate=learning_rate,
        lr_schedule=lr_schedule,
        beta=beta,
        reanchor=reanchor,
        reward_kwargs={"delta": delta, "eta": eta},
    )


def run_then_walk(
    run_epochs: float = 3,
    walk_epochs: float = 2,
    delta: float = 10.0,
    eta: float = 0.2,
    walk_reward: str = "walk",
    run_learning_rate: float | None = None,
    walk_learning_rate: float | None = None,
    run_beta: float | None = None,
    walk_beta: float | None = None,
    lr_schedule: str = "constant",
) -> list[Stage]:
    """Run, then Walk: the paper's schedule.

    Run optimises PDMS with the SFT policy as KL reference; Walk optimises the gated reward
    ``I_safe * (NC + DAC + R_end)`` with the Run checkpoint as KL reference (re-anchored at the switch).
    3 + 2 epochs is the paper's AutoDrive-P3 setting, 5 + 1 its ReCogDrive setting.

    :param run_epochs: Run length in epochs
    :param walk_epochs: Walk length in epochs
    :param delta: Walk endpoint step in metres
    :param eta: Walk endpoint decrement per step
    :param walk_reward: the Walk reward: ``"walk"`` or an ablation preset (``"walk_dac"``, ``"walk_dac_nc_ttc"``,
        ``"walk_released"``, see :data:`sb3_rtw.rewards.WALK_PRESETS`)
    :param run_learning_rate: Run's learning rate (None: the model's)
    :param walk_learning_rate: Walk's learning rate (None: the model's)
    :param run_beta: Run's KL weight (None: the model's)
    :param walk_beta: Walk's KL weight (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"`` within each stage
    """
    return [
        _run_stage(run_epochs, run_learning_rate, run_beta, lr_schedule),
        _walk_stage("walk", walk_reward, walk_epochs, walk_learning_rate, walk_beta, lr_schedule, delta, eta),
    ]


def only_run(
    epochs: float = 3,
    learning_rate: float | None = None,
    beta: float | None = None,
    lr_schedule: str = "constant",
) -> list[Stage]:
    """Run only: PDMS-reward GRPO from the SFT checkpoint (the Run-only ablation / common RL baseline).

    :param epochs: length in epochs
    :param learning_rate: learning rate (None: the model's)
    :param beta: KL weight (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"``
    """
    return [_run_stage(epochs, learning_rate, beta, lr_schedule)]


def only_walk(
    epochs: float = 2,
    delta: float = 10.0,
    eta: float = 0.2,
    walk_reward: str = "walk",
    learning_rate: float | None = None,
    beta: float | None = None,
    lr_schedule: str = "constant",
) -> list[Stage]:
    """Walk only: the gated endpoint-and-safety reward straight from SFT (the Walk-only ablation).

    :param epochs: length in epochs
    :param delta: endpoint step in metres
    :param eta: endpoint decrement per step
    :param walk_reward: ``"walk"`` or an ablation preset
    :param learning_rate: learning rate (None: the model's)
    :param beta: KL weight (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"``
    """
    return [_walk_stage("walk", walk_reward, epochs, learning_rate, beta, lr_schedule, delta, eta)]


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
) -> list[Stage]:
    """Safety first: Walk with a tight endpoint step relaxed over sub-stages, then Run (AutoDrive-P3's original).

    Sub-stage ``walk_i`` uses the endpoint step ``deltas[i]``: a small ``delta`` rewards only endpoints very
    close to the human's, a larger one relaxes that. The sub-stages form one Walk phase: by default they keep
    the reference of the first one (``reanchor_substages=False``); Run is re-anchored to the end of Walk.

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
        )
        for i, (delta, stage_epochs) in enumerate(zip(deltas, epochs, strict=True))
    ]
    stages.append(_run_stage(run_epochs, run_learning_rate, run_beta, lr_schedule))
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
) -> list[Stage]:
    """One stage with the mixed reward ``run_weight * PDMS + walk_weight * R_walk / R_walk_max`` (ReCogDrive's).

    :param epochs: length in epochs
    :param run_weight: weight of PDMS
    :param walk_weight: weight of the normalised Walk reward
    :param delta: Walk endpoint step in metres
    :param eta: Walk endpoint decrement per step
    :param learning_rate: learning rate (None: the model's)
    :param beta: KL weight (None: the model's)
    :param lr_schedule: ``"constant"`` or ``"cosine"``
    """
    return [
        Stage(
            "walk_and_run",
            "mixed",
            epochs=epochs,
            learning_rate=learning_rate,
            lr_schedule=lr_schedule,
            beta=beta,
            reward_kwargs={"run_weight": run_weight, "walk_weight": walk_weight, "delta": delta, "eta": eta},
        )
    ]


#: The recipes by name (the CLI's ``--recipe``).
RECIPES: dict[str, Callable[..., list[Stage]]] = {
    "run_then_walk": run_then_walk,
    "only_run": only_run,
    "only_walk": only_walk,
    "walk_then_run": walk_then_run,
    "walk_and_run": walk_and_run,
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


__all__ = ["RECIPES", "get_recipe", "only_run", "only_walk", "run_then_walk", "walk_and_run", "walk_then_run"]
