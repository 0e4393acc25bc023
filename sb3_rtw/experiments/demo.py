"""The main job: SFT -> Run -> Walk on rtw_drive, with a NAVSIM-format table and the paper's figures.

``sb3-rtw demo`` (see :func:`run_demo`), one function per step:

1. **SFT**: behaviour cloning of the human plans of rtw_drive's ``train`` split (``sft_scenes`` scenes,
   5% held out for validation) into a fresh GRPO model (:func:`_make_model`) -> ``sft.zip`` (:func:`_sft_step`).
2. **Run** then **Walk**: GRPO on :class:`rtw_drive.DrivingVecEnv` with
   ``StageScheduleCallback(recipes.run_then_walk(run_epochs, walk_epochs))``: Run optimises PDMS with the
   SFT policy as KL reference, Walk the gated endpoint-and-safety reward with the Run checkpoint as
   reference -> ``run_end.zip``, ``walk_end.zip``. A stage *epoch* is one pass over ``rl_scenes`` scenes
   of the train split (the first ``rl_scenes`` seeds of ``suite_seeds("train")``), so that the default
   budget fits in 15 minutes on 2 cores (:func:`_run_walk_step`).
3. **Tables and figures** (in ``out``): ``table.md`` (navtest, rows Human, Constant velocity, SFT, Run,
   Walk; NC DAC EP TTC C PDMS and EPDMS, mean x 100), ``evolution.png`` (EP, NC, DAC, TTC, PDMS of the
   deterministic plan on a fixed subset of ``eval_scenes`` navtest scenes, evaluated ``evals_per_epoch``
   times per epoch during training; Run and Walk shaded), ``panels.png`` (bird's-eye panels Human / SFT /
   Run / Walk with their scores, on the subset scenes where Walk most improves on Run, Run on SFT, and
   Walk most loses to Run), ``summary.json`` and TensorBoard logs in ``out/tb`` (:func:`_table_step`,
   :func:`_figures_step`, :func:`_write_summary`).

Default budget (:class:`DemoConfig`) and why, for 15 minutes on 2 shared cores:

- SFT on all 4,096 train scenes, 30 epochs (the held-out L2 error stops improving after about 20).
  The Gaussian's log-std is then set to its maximum-likelihood value (see :func:`sb3_rtw.sft.behaviour_cloning`).
- Run 3 epochs then Walk 2 epochs (the paper's AutoDrive-P3 setting) over the first 512 train scenes.
  Scoring a scene for the first time builds its per-scene caches (EP reference proposals), the dominant
  one-off cost, which is why an epoch is over a 512-scene subset rather than the whole split.
- GRPO as the paper's release trains (:func:`sb3_rtw.recipes.release_grpo_kwargs`, the settings of
  ``sb3-rtw recipes`` and ``configs/*.yaml``): rollouts of 128 queries x 8 plans used for 4 optimizer steps of
  32 queries (4 rollouts per epoch, 16 optimizer steps), KL weight 1e-3, clipping 0.2 / 0.3, token-mean loss,
  AdamW (weight decay 1e-2) at a constant 1e-6, a fresh optimizer for Walk. Until sb3-rtw 0.1 the demo trained
  at 1e-5 with one step per rollout of 64 queries and KL weight 0.04: its Run then lost more safety than Walk
  won back (navtest PDMS SFT 91.5, Run 89.5, Walk 90.7 on seed 0; README). The evolution figure evaluates a
  fixed subset of 256 navtest scenes twice per epoch; the final table uses all 1,024 navtest scenes.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import rtw_drive
import torch as th
from stable_baselines3.common.logger import configure

from sb3_rtw import recipes
from sb3_rtw.experiments.checkpoints import (
    CHECKPOINT,
    Interrupted,
    PeriodicCheckpoint,
    StopOnInterrupt,
    graceful_interrupt,
    latest_checkpoint,
    no_traceback_on_interrupt,
    stage_summary,
    write_json,
)
from sb3_rtw.experiments.common import PLANNERS, clone_human_plans, default_policy_kwargs, rollout_envs, train_subset_env
from sb3_rtw.experiments.evaluation import SubsetEvaluator, navtest_table, predict_plans, score_plans, subset_observations
from sb3_rtw.experiments.plotting import driving_plan_renderer, markdown_table, plot_bev_panels, plot_stage_evolution
from sb3_rtw.grpo import GRPO
from sb3_rtw.schedule import StageScheduleCallback
from sb3_rtw.stages import schedule_timesteps
from sb3_rtw.tb import GroupSpreadCallback, PeriodicEvalCallback, PlanImageCallback, log_hparams


@dataclasses.dataclass
class DemoConfig:
    """Budgets and hyperparameters of the demo (the defaults are the documented 15-minute run).

    :param planner: ``"gaussian"``, ``"token"`` or ``"diffusion"``
    :param seed: seed of the model, the SFT shuffling and GRPO's epoch order
    :param out: output folder
    :param n_envs: sub-envs of the training DrivingVecEnv (None: ``batch_size * group_size``, a GRPO rollout scored
        in one call, :func:`~sb3_rtw.experiments.common.rollout_envs`)
    :param sft_scenes: train scenes whose human plans are cloned (5% of them held out for validation)
    :param sft_epochs: SFT passes over the demonstrations
    :param sft_batch_size: SFT minibatch size
    :param sft_learning_rate: SFT Adam learning rate
    :param rl_scenes: train scenes one Run / Walk epoch iterates (the first seeds of the train split)
    :param run_epochs: Run stage length in epochs
    :param walk_epochs: Walk stage length in epochs
    :param walk_delta: the Walk endpoint step delta in metres (the paper's 10 m by default)
    :param walk_eta: the Walk endpoint decrement per step (the paper's 0.2)
    :param group_size: GRPO samples per query
    :param batch_size: GRPO queries per rollout
    :param minibatch_size: plans per GRPO optimizer step (None: one step on the whole rollout)
    :param learning_rate: GRPO learning rate
    :param n_epochs: GRPO optimisation passes per batch
    :param beta: KL weight to the reference policy
    :param clip_range_high: GRPO's upper clipping epsilon (the lower one is GRPO's 0.2)
    :param loss_type: GRPO's loss aggregation
    :param optimizer: the GRPO optimizer's name (:func:`sb3_rtw.policies.resolve_optimizer_class`)
    :param weight_decay: its weight decay (AdamW)
    :param eval_scenes: size of the fixed navtest subset evaluated during training (evolution figure)
    :param evals_per_epoch: evaluations of that subset per stage epoch
    :param final_scenes: navtest scenes of the final table (None: all 1,024)
    :param panel_scenes: scenes in the bird's-eye panels
    :param image_every: GRPO updates between two TensorBoard images of sampled plans
    :param policy_kwargs: extra policy keyword arguments
    :param threads: torch intra-op threads for the whole run. The results depend on the order of floating-point
        reductions, which depends on the thread count (the same seed gives SFT PDMS 84.3 with 1 thread and 56.7
        with 2 on the default budgets), so the demo pins it: its table then repeats on the same machine (another CPU
        may still differ in the last digits: the order of a reduction also depends on the CPU's vector width).
    :param checkpoint_every: save ``out/checkpoint.zip`` every this many GRPO timesteps (None: only at the stage
        ends and on Ctrl-C)
    :param smoke_test: the budget is ``--quick``'s (:meth:`quick`), a smoke test: the printed verdict says so
    """

    planner: str = "gaussian"
    seed: int = 0
    out: str = "runs/demo"
    n_envs: int | None = None
    sft_scenes: int = 4096
    sft_epochs: int = 30
    sft_batch_size: int = 256
    sft_learning_rate: float = 1e-3
    rl_scenes: int = 512
    run_epochs: float = 3
    walk_epochs: float = 2
    walk_delta: float = 10.0
    walk_eta: float = 0.2
    group_size: int = 8
    batch_size: int = 128
    minibatch_size: int | None = 256
    learning_rate: float = 1e-6
    n_epochs: int = 1
    beta: float = 1e-3
    clip_range_high: float | None = 0.3
    loss_type: str = "bnpo"
    optimizer: str = "adamw"
    weight_decay: float = 1e-2
    eval_scenes: int = 256
    evals_per_epoch: int = 2
    final_scenes: int | None = None
    panel_scenes: int = 3
    image_every: int = 8
    policy_kwargs: dict[str, Any] | None = None
    threads: int = 1
    checkpoint_every: int | None = None
    smoke_test: bool = False

    @classmethod
    def quick(cls, **overrides: Any) -> DemoConfig:
        """The ``--quick`` budget, a smoke test (about 30 s of CPU): every step runs, on tiny subsets."""
        values: dict[str, Any] = dict(
            smoke_test=True,
            sft_scenes=256,
            sft_epochs=8,
            rl_scenes=64,
            run_epochs=1,
            walk_epochs=1,
            group_size=4,
            batch_size=16,
            minibatch_size=32,
            eval_scenes=32,
            evals_per_epoch=2,
            final_scenes=64,
            panel_scenes=2,
            image_every=2,
        )
        values.update(overrides)
        return cls(**values)

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"planner must be one of {sorted(PLANNERS)}, got {self.planner!r}")
        for name in ("n_envs", "sft_scenes", "sft_epochs", "rl_scenes", "batch_size", "eval_scenes"):
            if (name != "n_envs" or self.n_envs is not None) and int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("run_epochs", "walk_epochs"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.group_size < 2:
            raise ValueError(f"group_size must be >= 2, got {self.group_size}")
        if self.sft_scenes < 20:
            raise ValueError(f"sft_scenes must be >= 20 (5% are held out), got {self.sft_scenes}")
        if self.checkpoint_every is not None and int(self.checkpoint_every) < 1:
            raise ValueError(f"checkpoint_every must be a positive number of timesteps or None, got {self.checkpoint_every}")

    @classmethod
    def load(cls, folder: str) -> DemoConfig:
        """The config of the demo run in ``folder`` (its ``demo_config.json``), with ``out`` set to ``folder``."""
        path = os.path.join(folder, DEMO_CONFIG)
        if not os.path.isdir(folder):
            raise FileNotFoundError(f"--resume: no such folder {folder!r}")
        if not os.path.exists(path):
            raise FileNotFoundError(f"--resume: {folder!r} holds no {DEMO_CONFIG} (was it written by sb3-rtw demo?)")
        with open(path) as f:
            values = json.load(f)
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{**{k: v for k, v in values.items() if k in known}, "out": folder})


#: the files of a demo run that ``--resume`` reads besides the checkpoints
DEMO_CONFIG, SFT_HISTORY, PROGRESS = "demo_config.json", "sft_history.json", "progress.json"


#: how the bird's-eye panels pick their scenes: (label, planner gaining, planner losing), in this order
PANEL_PICKS = (("Walk fixes Run", "Walk", "Run"), ("Run fixes SFT", "Run", "SFT"), ("Walk loses to Run", "Run", "Walk"))


def _pick_panel_scenes(scores: Mapping[str, Mapping[str, np.ndarray]], n: int) -> tuple[list[int], list[str]]:
    """Scenes for the panels: for each of :data:`PANEL_PICKS` the scene with the largest PDMS difference
    between the two planners (distinct scenes; ties: lowest index), then the scenes where all planners differ most.
    """
    pdms = {name: np.asarray(s["pdms"], dtype=np.float64) for name, s in scores.items()}
    chosen: list[int] = []
    labels: list[str] = []
    for label, better, worse in PANEL_PICKS:
        if len(chosen) >= n or better not in pdms or worse not in pdms:
            continue
        gain = pdms[better] - pdms[worse]
        gain[chosen] = -np.inf
        best = int(np.argmax(gain))
        if gain[best] > 0:
            chosen.append(best)
            labels.append(label)
    spread = np.max(list(pdms.values()), axis=0) - np.min(list(pdms.values()), axis=0)
    spread[chosen] = -np.inf
    for i in np.argsort(-spread, kind="stable"):
        if len(chosen) >= n:
            break
        chosen.append(int(i))
        labels.append("largest spread")
    return chosen, labels


def run_demo(
    config: DemoConfig | None = None, progress_bar: bool = True, verbose: int = 1, resume: bool = False
) -> dict[str, Any]:
    """Run SFT -> Run -> Walk and write the table and figures (see the module docstring).

    Runs with ``config.threads`` torch threads and restores the previous setting afterwards. Ctrl-C during Run or
    Walk saves ``out/checkpoint.zip`` (and the evaluations so far) and raises
    :class:`~sb3_rtw.experiments.checkpoints.Interrupted`; ``resume=True`` continues the run in ``config.out`` from
    its furthest checkpoint with the same stage schedule (``sb3-rtw demo --resume DIR``).

    :param config: budgets and hyperparameters (default :class:`DemoConfig`; for a resume, :meth:`DemoConfig.load`)
    :param progress_bar: show progress bars (SFT epochs, GRPO timesteps, evaluation)
    :param verbose: print the phases, the evaluations and the final table
    :param resume: continue the run in ``config.out`` (SFT is skipped once ``sft.zip`` exists)
    :return: see :func:`_run_demo`
    """
    config = config or DemoConfig()
    if int(config.threads) < 1:
        raise ValueError(f"threads must be a positive integer, got {config.threads!r}")
    previous = th.get_num_threads()
    th.set_num_threads(int(config.threads))
    try:
        return _run_demo(config, progress_bar=progress_bar, verbose=verbose, resume=resume)
    finally:
        th.set_num_threads(previous)


class _DemoRun:
    """What the steps of one demo run share: its config, the files written, the timings and the progress log.

    :param config: budgets and hyperparameters
    :param verbose: print the phases
    """

    def __init__(self, config: DemoConfig, verbose: int = 1):
        self.config = config
        self.out = config.out
        self.verbose = verbose
        #: the files written, by key (``sft``, ``run_end``, ``walk_end``, ``table``, ``evolution``, ...)
        self.paths: dict[str, str] = {}
        #: seconds per phase
        self.timings: dict[str, float] = {}
        self.t_start = time.perf_counter()

    def say(self, msg: str) -> None:
        if self.verbose:
            print(f"[demo {time.perf_counter() - self.t_start:6.1f}s] {msg}", flush=True)


@dataclasses.dataclass
class _RunWalkResult:
    """What the Run -> Walk step leaves to the report: the stage switches, the evaluations, the navtest subset."""

    transitions: list[tuple[str, int]]
    history: list[dict[str, Any]]
    eval_scenes: list[Any]
    eval_obs: np.ndarray
    timesteps_per_epoch: int


def _make_model(run: _DemoRun, rl_seeds: np.ndarray) -> tuple[Any, GRPO]:
    """The training env over the ``rl_seeds`` train scenes and a fresh GRPO model of the configured planner.

    :return: ``(venv, model)``
    """
    config = run.config
    venv = train_subset_env(rollout_envs(config.n_envs, config.batch_size, config.group_size), rl_seeds)
    optimizer_kwargs = {"weight_decay": config.weight_decay} if config.optimizer.lower() == "adamw" else {}
    policy_kwargs = {
        **default_policy_kwargs(config.planner),
        "optimizer_class": config.optimizer,
        "optimizer_kwargs": optimizer_kwargs,
        **(config.policy_kwargs or {}),
    }
    model = GRPO(
        PLANNERS[config.planner],
        venv,
        learning_rate=config.learning_rate,
        group_size=config.group_size,
        batch_size=config.batch_size,
        minibatch_size=config.minibatch_size,
        n_epochs=config.n_epochs,
        beta=config.beta,
        clip_range_high=config.clip_range_high,
        loss_type=config.loss_type,
        policy_kwargs=policy_kwargs,
        tensorboard_log=os.path.join(run.out, "tb"),
        seed=config.seed,
        verbose=0,
    )
    run.say(
        f"planner {config.planner} ({type(model.policy).__name__}), "
        f"{sum(p.numel() for p in model.policy.parameters())} parameters"
    )
    return venv, model


def _sft_step(run: _DemoRun, model: GRPO, demo_seeds: np.ndarray, progress_bar: bool) -> dict[str, list[float]]:
    """SFT: clone the human plans of ``demo_seeds`` (the first 5% held out) into ``model`` -> ``sft.zip``.

    :return: the behaviour-cloning history (see :func:`sb3_rtw.sft.behaviour_cloning`)
    """
    config = run.config
    t0 = time.perf_counter()
    sft_logger = configure(os.path.join(run.out, "tb", "sft"), ["tensorboard"])
    history = clone_human_plans(
        model,
        demo_seeds,
        progress_bar=progress_bar,
        epochs=config.sft_epochs,
        batch_size=config.sft_batch_size,
        learning_rate=config.sft_learning_rate,
        seed=config.seed,
        logger=sft_logger,
    )
    sft_logger.close()
    run.paths["sft"] = os.path.join(run.out, "sft.zip")
    model.save(run.paths["sft"])
    write_json(os.path.join(run.out, SFT_HISTORY), history)
    run.timings["sft"] = time.perf_counter() - t0
    run.say(f"SFT done: train loss {history['loss'][-1]:.3f}, held-out L2 {history['val_l2'][-1]:.2f} m -> {run.paths['sft']}")
    return history


def _run_walk_step(
    run: _DemoRun, model: GRPO, rl_seeds: np.ndarray, eval_seeds: np.ndarray, progress_bar: bool, resumed: bool = False
) -> _RunWalkResult:
    """Run then Walk with GRPO -> ``run_end.zip``, ``walk_end.zip`` (saved by the stage schedule).

    The ``eval_seeds`` navtest scenes are evaluated during training (the evolution figure's records). The budget is
    :func:`~sb3_rtw.stages.schedule_timesteps` (whole updates), so Walk always runs its full length.

    :param resumed: ``model`` was loaded from a checkpoint of this run: continue its schedule (and its evaluations)
    """
    config = run.config
    t0 = time.perf_counter()
    eval_scenes, eval_obs = subset_observations("navtest", eval_seeds)
    evaluator = SubsetEvaluator(eval_scenes, eval_obs)
    timesteps_per_epoch = len(rl_seeds) * config.group_size
    stages = recipes.run_then_walk(
        run_epochs=config.run_epochs, walk_epochs=config.walk_epochs, delta=config.walk_delta, eta=config.walk_eta
    )
    total_timesteps = schedule_timesteps(stages, len(rl_seeds), config.group_size, config.batch_size)
    schedule = StageScheduleCallback(stages, save_dir=run.out)
    evaluation = PeriodicEvalCallback(
        evaluator,
        eval_freq=max(1, timesteps_per_epoch // config.evals_per_epoch),
        timesteps_per_epoch=timesteps_per_epoch,
        stage_fn=lambda m: schedule.current_stage.name,
        verbose=run.verbose,
    )
    images = PlanImageCallback(driving_plan_renderer(eval_scenes[:2], eval_obs[:2]), every_n_updates=config.image_every)
    progress_path = os.path.join(run.out, PROGRESS)
    if resumed and os.path.exists(progress_path):
        with open(progress_path) as f:
            evaluation.history = list(json.load(f).get("history", []))

    def save_progress() -> None:
        write_json(progress_path, {"history": evaluation.history})

    callbacks: list[Any] = [schedule, evaluation, GroupSpreadCallback(), images]
    checkpoint = os.path.join(run.out, CHECKPOINT)
    if config.checkpoint_every:
        callbacks.append(PeriodicCheckpoint(checkpoint, int(config.checkpoint_every), on_save=save_progress))
    done = resumed and bool((model.schedule_state or {}).get("done"))
    with graceful_interrupt() as flag:
        callbacks.append(StopOnInterrupt(flag))
        if not done:
            budget = total_timesteps - model.num_timesteps if resumed else total_timesteps
            model.learn(
                max(1, budget),
                callback=callbacks,
                progress_bar=progress_bar,
                tb_log_name="run_then_walk",
                reset_num_timesteps=not resumed,
            )
    if flag.requested:
        model.save(checkpoint)
        save_progress()
        raise Interrupted(
            f"interrupted at timestep {model.num_timesteps} in {stage_summary(schedule)}: saved {checkpoint}; "
            f"continue with: sb3-rtw demo --resume {run.out}",
            checkpoint,
        )
    save_progress()
    run.timings["run_walk"] = time.perf_counter() - t0
    run.paths["run_end"] = os.path.join(run.out, "run_end.zip")
    run.paths["walk_end"] = os.path.join(run.out, "walk_end.zip")
    transitions = [(str(name), int(ts)) for name, ts in (model.schedule_state or {}).get("transitions", [])]
    run.say(f"Run -> Walk done in {run.timings['run_walk']:.0f}s; stage switches {transitions}")
    return _RunWalkResult(transitions, list(evaluation.history), eval_scenes, eval_obs, timesteps_per_epoch)


def _table_step(
    run: _DemoRun, model: GRPO, models: Mapping[str, Any], n_final: int, progress_bar: bool = False
) -> tuple[dict[str, dict[str, float]], str]:
    """The navtest table of ``models`` -> ``table.md``, and the hyperparameters with Walk's scores in TensorBoard.

    :return: the rows and the markdown table
    """
    config = run.config
    rows = navtest_table(models, n_scenes=config.final_scenes, progress_bar=progress_bar)
    table_md = markdown_table(rows)
    run.paths["table"] = os.path.join(run.out, "table.md")
    with open(run.paths["table"], "w") as f:
        f.write(
            f"navtest ({n_final} scenes), planner {config.planner}, seed {config.seed}; "
            "mean x 100, EPDMS with the human filter\n\n"
        )
        f.write(table_md)
    if getattr(model, "_logger", None) is None:  # a resumed run whose training had ended: nothing logged yet here
        model.set_logger(configure(os.path.join(run.out, "tb", "report"), ["tensorboard"]))
    log_hparams(
        model.logger,
        {**{k: v for k, v in dataclasses.asdict(config).items() if k not in ("policy_kwargs", "out")}},
        {"hparams/navtest_pdms": rows["Walk"]["pdms"], "hparams/navtest_epdms": rows["Walk"].get("epdms", float("nan"))},
        step=model.num_timesteps,
    )
    return rows, table_md


def _figures_step(
    run: _DemoRun, stages: _RunWalkResult, models: Mapping[str, Any], eval_seeds: np.ndarray
) -> list[dict[str, Any]]:
    """The evolution figure (``evolution.png``) and the bird's-eye panels (``panels.png``).

    :return: the evolution figure's records
    """
    config = run.config
    # the evolution figure: the SFT point at epoch 0, then the in-training evaluations
    records = [dict(r) for r in stages.history]
    for record in records:
        record["stage"] = (record.get("stage") or "run").lower()
    if records:
        records[0]["stage"] = "sft"
    transitions = [(name, ts / stages.timesteps_per_epoch) for name, ts in stages.transitions]
    run.paths["evolution"] = plot_stage_evolution(
        records,
        os.path.join(run.out, "evolution.png"),
        transitions=transitions or None,
        title=f"Run-then-Walk ({config.planner}): deterministic plans on {len(eval_seeds)} navtest scenes",
    )

    # bird's-eye panels of the subset scenes where Walk fixes Run, Run fixes SFT and Walk loses to Run (PANEL_PICKS)
    eval_scenes, eval_obs = stages.eval_scenes, stages.eval_obs
    plans = {"Human": np.stack([s.human_plan for s in eval_scenes])}
    plans.update({name: predict_plans(m, eval_obs) for name, m in models.items()})
    scores = {name: score_plans(eval_scenes, p) for name, p in plans.items()}
    chosen, reasons = _pick_panel_scenes({k: v for k, v in scores.items() if k != "Human"}, config.panel_scenes)
    run.paths["panels"] = plot_bev_panels(
        [eval_scenes[i] for i in chosen],
        {name: p[chosen] for name, p in plans.items()},
        {name: {k: v[chosen] for k, v in s.items()} for name, s in scores.items()},
        os.path.join(run.out, "panels.png"),
        scene_labels=[f"navtest seed {int(eval_seeds[i])}: {why}" for i, why in zip(chosen, reasons, strict=True)],
    )
    return records


def _write_summary(
    run: _DemoRun,
    rows: Mapping[str, Mapping[str, float]],
    stages: _RunWalkResult,
    records: list[dict[str, Any]],
    sft_history: Mapping[str, Any],
) -> dict[str, Any]:
    """The run's summary -> ``summary.json`` (see :func:`_run_demo` for its keys)."""
    summary = {
        "config": dataclasses.asdict(run.config),
        "table": rows,
        "paths": run.paths,
        "timings": run.timings,
        "transitions": [(name, int(ts)) for name, ts in stages.transitions],
        "history": records,
        "sft_history": sft_history,
    }
    run.paths["summary"] = os.path.join(run.out, "summary.json")
    with open(run.paths["summary"], "w") as f:
        json.dump(summary, f, indent=2, default=float)
    return summary


def verdict(rows: Mapping[str, Mapping[str, float]], config: DemoConfig) -> str:
    """The demo's one-line verdict: what was measured on its one seed, and what that can and cannot say.

    One seed cannot say whether Walk beats Run and SFT (the difference between two CPUs running the same command is
    of the size of the demo's effect), so the line states the measured PDMS and differences and points to ``sb3-rtw
    recipes`` (seeds and paired intervals); under ``--quick`` it says that the budget is a smoke test.
    """
    walk, run_pdms, sft = (round(float(rows[name]["pdms"]), 1) + 0.0 for name in ("Walk", "Run", "SFT"))  # no "-0.0"
    line = (
        f"navtest PDMS, seed {config.seed}: SFT {sft:.1f}, Run {run_pdms:.1f}, Walk {walk:.1f} "
        f"(Walk - Run {walk - run_pdms:+.1f}, Walk - SFT {walk - sft:+.1f})"
    )
    if max(abs(walk - sft), abs(run_pdms - sft)) < 0.05:
        line += "; Run and Walk left SFT's PDMS unchanged"
    if config.smoke_test:
        return line + "; --quick is a smoke test: its budget checks that every step runs, too small to compare the stages"
    return line + "; one seed is no verdict: sb3-rtw recipes compares the recipes over seeds with paired intervals"


def _print_summary(run: _DemoRun, rows: Mapping[str, Mapping[str, float]], table_md: str, n_final: int) -> None:
    """Print the final table, the verdict, the files written and the timings (of this process: a resumed run did
    its SFT earlier)."""
    paths, timings = run.paths, run.timings
    print()
    print(f"navtest ({n_final} scenes), mean x 100:")
    print(table_md)
    print(verdict(rows, run.config))
    for key in ("table", "evolution", "panels", "summary", "sft", "run_end", "walk_end"):
        if key in paths:
            print(f"  {key:10s} {paths[key]}")
    print(f"  tensorboard --logdir {os.path.join(run.out, 'tb')}")
    parts = ", ".join(f"{k} {timings[k]:.0f}s" for k in ("sft", "run_walk", "report") if k in timings)
    resumed = "; resumed: SFT ran before" if "sft" not in timings else ""
    print(f"total {timings['total']:.0f}s ({parts}{resumed})")


def _run_demo(config: DemoConfig, progress_bar: bool = True, verbose: int = 1, resume: bool = False) -> dict[str, Any]:
    """Run SFT -> Run -> Walk and write the table and figures (see the module docstring).

    :param config: budgets and hyperparameters (default :class:`DemoConfig`)
    :param progress_bar: show progress bars (SFT epochs, GRPO timesteps)
    :param verbose: print the phases, the evaluations and the final table
    :return: a summary: ``table`` (rows), ``paths`` (files written), ``timings`` (seconds per phase),
        ``transitions`` (stage switches), ``history`` (the evolution figure's records), ``config``
    """
    os.makedirs(config.out, exist_ok=True)
    run = _DemoRun(config, verbose=verbose)
    th.manual_seed(config.seed)
    train_seeds = np.asarray(rtw_drive.suite_seeds("train"))
    navtest_seeds = np.asarray(rtw_drive.suite_seeds("navtest"))
    rl_seeds = train_seeds[: config.rl_scenes]
    eval_seeds = navtest_seeds[: config.eval_scenes]

    venv, model = _make_model(run, rl_seeds)
    start = latest_checkpoint(config.out, ["sft.zip", "run_end.zip", "walk_end.zip", CHECKPOINT]) if resume else None
    if start is None:
        write_json(os.path.join(config.out, DEMO_CONFIG), dataclasses.asdict(config))
        with no_traceback_on_interrupt(f"SFT (nothing saved; sb3-rtw demo --resume {config.out} runs it again)"):
            sft_history = _sft_step(run, model, train_seeds[: config.sft_scenes], progress_bar)
    else:
        model = GRPO.load(start, env=venv, tensorboard_log=os.path.join(config.out, "tb"))
        run.paths["sft"] = os.path.join(config.out, "sft.zip")
        with open(os.path.join(config.out, SFT_HISTORY)) as f:
            sft_history = json.load(f)
        run.say(f"resuming from {start} at timestep {model.num_timesteps}")
    stages = _run_walk_step(run, model, rl_seeds, eval_seeds, progress_bar, resumed=start is not None)

    t0 = time.perf_counter()
    models = {
        "SFT": GRPO.load(run.paths["sft"], device="cpu"),
        "Run": GRPO.load(run.paths["run_end"], device="cpu"),
        "Walk": GRPO.load(run.paths["walk_end"], device="cpu"),
    }
    n_final = config.final_scenes or len(navtest_seeds)
    with no_traceback_on_interrupt(f"the report (the checkpoints are saved; sb3-rtw demo --resume {config.out} redoes it)"):
        rows, table_md = _table_step(run, model, models, n_final, progress_bar)
        records = _figures_step(run, stages, models, eval_seeds)
    run.timings["report"] = time.perf_counter() - t0
    run.timings["total"] = time.perf_counter() - run.t_start
    summary = _write_summary(run, rows, stages, records, sft_history)
    venv.close()
    if verbose:
        _print_summary(run, rows, table_md, n_final)
    return summary
