"""``sb3-rtw recipes``: the paper's recipe comparison on rtw_drive, as one command.

Per seed, one SFT checkpoint (behaviour cloning of the train split's human plans), then from that same checkpoint
every recipe of :mod:`sb3_rtw.recipes` at the same total budget of ``epochs`` passes over ``rl_scenes`` train
scenes (default 5, the paper's Run-then-Walk budget), and a PPO row: SB3's ``PPO`` from the same SFT on the PDMS
reward, what an SB3 user would try instead. With ``baseline_epochs`` (the paper's 10) the four baselines also run
that long, as extra rows. Every trial ends with the NAVSIM-format table on ``suite`` and records a curve of PDMS,
EP, NC (and the other sub-scores) on a fixed subset of the suite after every ``1 / evals_per_epoch`` epoch.

Outputs in ``out``: ``recipes.md`` (mean and 95 % interval over seeds per NAVSIM column, and the paired difference
of Run-then-Walk against every other row with its interval), ``recipes.json`` (``{"recipes": {name: {metric:
{"mean", "ci95", "per_seed"}}}, "paired": ..., "curves": ..., "epochs_to_best_baseline": ..., "config": ...}``),
``recipes.png`` (the paper's Fig. 1: PDMS, EP and NC against epoch for every recipe, and the epochs Run-then-Walk
needs to reach the best baseline's final PDMS) and per trial a folder ``seed_<s>/<row>/`` with its checkpoints and
``result.json``.

How a stage split is chosen at the same budget ``E`` (in whole GRPO updates, so that every recipe trains on the
same number of samples): Run-then-Walk runs Run for 3/5 of ``E`` and Walk for 2/5 (3 + 2 at ``E = 5``, the paper's
AutoDrive-P3 setting); Walk-then-Run the same phases in the other order, its Walk phase in three sub-stages of
endpoint steps ``delta / 4, delta / 2, delta``; Only Run, Only Walk and Walk-and-Run one stage of ``E``.

**Trials are independent.** A trial is a pure function of its picklable :class:`TrialSpec` (:func:`run_trial`
returns a result dict; it sets the torch thread count and every seed it uses), so :func:`run_trials` can run them
in this process, in a process pool or on any executor with ``submit(fn, spec) -> future`` (a Ray wrapper) and
get identical results, given one filesystem for the SFT checkpoints. The SFT trials of all seeds run first, the
others afterwards (they start from the SFT checkpoint of their seed).

Modules: :mod:`~sb3_rtw.experiments.recipes.config` (the settings, the rows, the trial specs),
:mod:`~sb3_rtw.experiments.recipes.trials` (one trial, and running many), :mod:`~sb3_rtw.experiments.recipes.report`
(:func:`run_recipes`, the statistics, recipes.md and the figure).
"""

from sb3_rtw.experiments.recipes.config import (
    BASELINES,
    METRIC_TITLES,
    METRICS,
    RECIPE_NAMES,
    ROW_TITLES,
    ROWS,
    RUN_SHARE,
    SFT_FIELDS,
    WALK_REWARDS,
    RecipesConfig,
    TrialSpec,
    sft_path,
    trial_specs,
)
from sb3_rtw.experiments.recipes.report import (
    epochs_to_best_baseline,
    mean_ci95,
    plot_recipe_curves,
    recipes_markdown,
    run_recipes,
    summarize,
)
from sb3_rtw.experiments.recipes.trials import (
    CurveCallback,
    RescaledPPO,
    ppo_from_planner,
    rescale_action,
    run_trial,
    run_trials,
    vec_rescale_action,
)

__all__ = [
    "BASELINES",
    "METRICS",
    "METRIC_TITLES",
    "RECIPE_NAMES",
    "ROWS",
    "ROW_TITLES",
    "RUN_SHARE",
    "SFT_FIELDS",
    "WALK_REWARDS",
    "CurveCallback",
    "RecipesConfig",
    "RescaledPPO",
    "TrialSpec",
    "epochs_to_best_baseline",
    "mean_ci95",
    "plot_recipe_curves",
    "ppo_from_planner",
    "recipes_markdown",
    "rescale_action",
    "run_recipes",
    "run_trial",
    "run_trials",
    "sft_path",
    "summarize",
    "trial_specs",
    "vec_rescale_action",
]
