"""``sb3-rtw recipes``: the paper's recipe comparison on rtw_drive, as one command (formerly
``sb3_rtw.experiments.recipes``, still importable under that name; :mod:`sb3_rtw.recipes` holds the stage recipes).

Per seed, one SFT checkpoint (behaviour cloning of the train split's human plans), then from that same checkpoint
every recipe of :mod:`sb3_rtw.recipes` at the same total budget of ``epochs`` passes over ``rl_scenes`` train
scenes (default 5, the paper's Run-then-Walk budget; ``protocol="paper"``: the paper's own budgets per row), and a
PPO row: SB3's ``PPO`` from the same SFT on the PDMS
reward, what an SB3 user would try instead. With ``baseline_epochs`` (the paper's 10) the four baselines also run
that long, as extra rows. Every trial ends with the NAVSIM-format table on ``suite`` and records a curve of PDMS,
EP, NC (and the other sub-scores) on a fixed subset of the suite after every ``1 / evals_per_epoch`` epoch.

Outputs in ``out``: ``recipes.md`` (mean and 95 % interval over seeds per NAVSIM column, and the paired difference
of Run-then-Walk against every other row with its interval), ``recipes.json`` (``{"recipes": {name: {metric:
{"mean", "ci95", "per_seed"}}}, "paired": ..., "curves": ..., "epochs_to_best_baseline": ..., "config": ...}``),
``recipes.png`` (the paper's Fig. 1: PDMS, EP and NC against epoch for every recipe, and the epochs Run-then-Walk
needs to reach the best baseline's final PDMS, counted from the first update), ``recipes_radar.png`` (the
sub-scores of every row, the paper's Fig. 1b) and per trial a folder ``seed_<s>/<row>/`` with its checkpoints and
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

Modules: :mod:`~sb3_rtw.experiments.recipe_table.config` (the settings, the rows, the trial specs),
:mod:`~sb3_rtw.experiments.recipe_table.trials` (one trial, and running many), :mod:`~sb3_rtw.experiments.recipe_table.report`
(:func:`run_recipes`, the statistics, recipes.md and the figures), :mod:`~sb3_rtw.experiments.recipe_table.sweep`
(:func:`run_sweep`: one table per learning rate or endpoint step, and the figure of PDMS against it).
"""

from sb3_rtw.experiments.recipe_table.config import (
    ALL_RECIPES,
    BASELINES,
    METRIC_TITLES,
    METRICS,
    PAPER_EPOCHS,
    PROTOCOLS,
    RECIPE_NAMES,
    ROW_TITLES,
    ROWS,
    RUN_SHARE,
    RUN_STOPS,
    SFT_FIELDS,
    WALK_AND_RUN_READINGS,
    WALK_REWARDS,
    RecipesConfig,
    TrialSpec,
    sft_path,
    trial_specs,
)
from sb3_rtw.experiments.recipe_table.report import (
    epochs_to_best_baseline,
    mean_ci95,
    plot_recipe_curves,
    plot_recipe_radar,
    recipes_markdown,
    run_recipes,
    summarize,
    walk_terms_summary,
)
from sb3_rtw.experiments.recipe_table.sweep import (
    SWEEP_OPTIONS,
    plot_sweep,
    regime_reading,
    regime_sentence,
    run_sweep,
    sweep_markdown,
)
from sb3_rtw.experiments.recipe_table.trials import (
    WALK_TERM_DELTAS,
    CurveCallback,
    RescaledPPO,
    WalkTermsRecorder,
    policy_kl,
    ppo_from_planner,
    rescale_action,
    run_trial,
    run_trials,
    vec_rescale_action,
)

__all__ = [
    "ALL_RECIPES",
    "BASELINES",
    "METRICS",
    "METRIC_TITLES",
    "PAPER_EPOCHS",
    "PROTOCOLS",
    "RECIPE_NAMES",
    "ROWS",
    "ROW_TITLES",
    "RUN_SHARE",
    "RUN_STOPS",
    "SFT_FIELDS",
    "SWEEP_OPTIONS",
    "WALK_AND_RUN_READINGS",
    "WALK_REWARDS",
    "WALK_TERM_DELTAS",
    "CurveCallback",
    "RecipesConfig",
    "RescaledPPO",
    "TrialSpec",
    "WalkTermsRecorder",
    "epochs_to_best_baseline",
    "mean_ci95",
    "plot_recipe_curves",
    "plot_recipe_radar",
    "plot_sweep",
    "policy_kl",
    "ppo_from_planner",
    "recipes_markdown",
    "regime_reading",
    "regime_sentence",
    "rescale_action",
    "run_recipes",
    "run_sweep",
    "run_trial",
    "run_trials",
    "sft_path",
    "summarize",
    "sweep_markdown",
    "trial_specs",
    "vec_rescale_action",
    "walk_terms_summary",
]
