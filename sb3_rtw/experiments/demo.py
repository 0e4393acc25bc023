"""The main job: SFT -> Run -> Walk on rtw_drive, with a NAVSIM-format table and the paper's figures.

``sb3-rtw demo`` (see :func:`run_demo`):

1. **SFT**: behaviour cloning of the human plans of rtw_drive's ``train`` split (``sft_scenes`` scenes,
   5% held out for validation) into a fresh GRPO model -> ``sft.zip``.
2. **Run** then **Walk**: GRPO on :class:`rtw_drive.DrivingVecEnv` with
   ``StageScheduleCallback(recipes.run_then_walk(run_epochs, walk_epochs))``: Run optimises PDMS with the
   SFT policy as KL reference, Walk the gated endpoint-and-safety reward with the Run checkpoint as
   reference -> ``run_end.zip``, ``walk_end.zip``. A stage *epoch* is one pass over ``rl_scenes`` scenes
   of the train split (the first ``rl_scenes`` seeds of ``suite_seeds("train")``), so that the default
   budget fits in 15 minutes on 2 cores.
3. **Tables and figures** (in ``out``): ``table.md`` (navtest, rows Human, Constant velocity, SFT, Run,
   Walk; NC DAC EP TTC C PDMS and EPDMS, mean x 100), ``evolution.png`` (EP, NC, DAC, TTC, PDMS of the
   deterministic plan on a fixed subset of ``eval_scenes`` navtest scenes, evaluated ``evals_per_epoch``
   times per epoch during training; Run and Walk shaded), ``panels.png`` (bird's-eye panels Human / SFT /
   Run / Walk with their scores, on the subset scenes where Walk most improves on Run, Run on SFT, and
   Walk most loses to Run), ``summary.json`` and TensorBoard logs in ``out/tb``.

Default budget (:class:`DemoConfig`) and why, for 15 minutes on 2 shared cores:

- SFT on all 4,096 train scenes, 30 epochs (the held-out L2 error stops improving after about 20).
  The Gaussian's log-std is then set to its maximum-likelihood value (see :func:`sb3_rtw.sft.behaviour_cloning`).
- Run 3 epochs then Walk 2 epochs (the paper's AutoDrive-P3 setting) over the first 512 train scenes,
  64 queries x 8 plans per update (512 plans; 8 updates per epoch, 40 in all). Scoring a scene for the
  first time builds its per-scene caches (EP reference proposals), the dominant one-off cost, which is
  why an epoch is over a 512-scene subset rather than the whole split.
- Learning rate 1e-5: with Adam every weight moves by about the learning rate at each update, and at 1e-4
  the plan's mean moves by more than the policy's own standard deviation per update (the SFT spread is a
  few decimetres): comfort fell from 99% to 3% of navtest plans within 8 updates. At 1e-5 the plans stay
  smooth; 64 queries per update (rather than 32) keeps comfort at its SFT level through Walk.
- KL weight 0.04 (GRPO's usual value). The evolution figure evaluates a fixed subset of 256 navtest
  scenes twice per epoch; the final table uses all 1,024 navtest scenes.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: ``--planner`` choices -> GRPO policy aliases
PLANNERS = {"gaussian": "RunWalkPolicy", "token": "TokenPolicy", "diffusion": "DiffusionPolicy"}

#: rows of the final table, in order
TABLE_ROWS = ("Human", "Constant velocity", "SFT", "Run", "Walk")


@dataclasses.dataclass
class DemoConfig:
    """Budgets and hyperparameters of the demo (the defaults are the documented 15-minute run).

    :param planner: ``"gaussian"``, ``"token"`` or ``"diffusion"``
    :param seed: seed of the model, the SFT shuffling and GRPO's epoch order
    :param out: output folder
    :param n_envs: sub-envs of the training DrivingVecEnv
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
    :param batch_size: GRPO queries per update
    :param learning_rate: GRPO learning rate
    :param n_epochs: GRPO optimisation passes per batch
    :param beta: KL weight to the reference policy
    :param eval_scenes: size of the fixed navtest subset evaluated during training (evolution figure)
    :param evals_per_epoch: evaluations of that subset per stage epoch
    :param final_scenes: navtest scenes of the final table (None: all 1,024)
    :param panel_scenes: scenes in the bird's-eye panels
    :param image_every: GRPO updates between two TensorBoard images of sampled plans
    :param policy_kwargs: extra policy keyword arguments
    :param threads: torch intra-op threads for the whole run. The results depend on the order of floating-point
        reductions, which depends on the thread count (the same seed gives SFT PDMS 84.3 with 1 thread and 56.7
        with 2 on the default budgets), so the demo pins it to make its table reproducible on any machine.
    """

    planner: str = "gaussian"
    seed: int = 0
    out: str = "runs/demo"
    n_envs: int = 64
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
    batch_size: int = 64
    learning_rate: float = 1e-5
    n_epochs: int = 1
    beta: float = 0.04
    eval_scenes: int = 256
    evals_per_epoch: int = 2
    final_scenes: int | None = None
    panel_scenes: int = 3
    image_every: int = 8
    policy_kwargs: dict[str, Any] | None = None
    threads: int = 1

    @classmethod
    def quick(cls, **overrides: Any) -> DemoConfig:
        """The ``--quick`` budget (about 2 minutes on 2 cores): every step runs, on tiny subsets."""
        values: dict[str, Any] = dict(
            n_envs=16,
            sft_scenes=256,
            sft_epochs=8,
            rl_scenes=64,
            run_epochs=1,
            walk_epochs=1,
            group_size=4,
            batch_size=16,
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
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("run_epochs", "walk_epochs"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.group_size < 2:
            raise ValueError(f"group_size must be >= 2, got {self.group_size}")
        if self.sft_scenes < 20:
            raise ValueError(f"sft_scenes must be >= 20 (5% are held out), got {self.sft_scenes}")


def default_policy_kwargs(planner: str) -> dict[str, Any]:
    """Network sizes of the demo's planners (the same MLP trunk for every head)."""
    if planner == "gaussian":
        # raw [-1, 1] maps onto the plan Box, so one initial std suits x, y and heading
        return dict(net_arch=[256, 256], action_scale="box", log_std_init=-2.0)
    return dict(net_arch=[256, 256])


def _subset_observations(suite: str, seeds: Sequence[int]) -> tuple[list[Any], np.ndarray]:
    """Scenes and vector observations of ``seeds`` of ``suite`` (via DrivingEnv.reset, as a planner sees them)."""
    import rtw_drive

    env = rtw_drive.DrivingEnv(suite=suite)
    obs, scenes = [], []
    for seed in seeds:
        o, _ = env.reset(seed=int(seed))
        obs.append(o)
        scenes.append(env.scene)
    env.close()
    return scenes, np.stack(obs)


def train_subset_env(n_envs: int, seeds: Sequence[int]) -> Any:
    """A DrivingVecEnv over the train scenes of ``seeds`` only (its ``query_seeds`` are those seeds).

    The scenes are the train split's own objects (shared with every other train env), so that the
    scorer's per-scene caches are shared too.
    """
    import rtw_drive

    env = rtw_drive.DrivingEnv(suite="train")
    scenes = [env.get_scene(int(s)) for s in seeds]
    return rtw_drive.DrivingVecEnv(num_envs=n_envs, scenes=scenes)


def predict_plans(model: Any, observations: np.ndarray, batch: int = 1024) -> np.ndarray:
    """Deterministic plans ``(n, 8, 3)`` of an SB3 model for a batch of observations."""
    plans = []
    for start in range(0, len(observations), batch):
        action, _ = model.predict(observations[start : start + batch], deterministic=True)
        plans.append(np.asarray(action, dtype=np.float64).reshape(-1, 8, 3))
    return np.concatenate(plans)


def score_plans(scenes: Sequence[Any], plans: np.ndarray) -> dict[str, np.ndarray]:
    """rtw_drive scores of one plan per scene: every metrics-contract key, shape ``(n,)``."""
    import rtw_drive

    scores = rtw_drive.score(list(scenes), np.asarray(plans)[:, None], on_invalid="zero")
    return {k: np.asarray(v)[:, 0] for k, v in scores.items() if np.ndim(v) == 2}


class SubsetEvaluator:
    """Means x 100 of the sub-scores of a model's deterministic plans on a fixed set of scenes."""

    KEYS = ("nc", "dac", "ep", "ttc", "comfort", "pdms", "epdms")

    def __init__(self, scenes: Sequence[Any], observations: np.ndarray):
        self.scenes = list(scenes)
        self.observations = observations

    def __call__(self, model: Any) -> dict[str, float]:
        scores = score_plans(self.scenes, predict_plans(model, self.observations))
        return {k: 100.0 * float(np.mean(scores[k])) for k in self.KEYS if k in scores}


def navtest_table(models: Mapping[str, Any], n_scenes: int | None = None) -> dict[str, dict[str, float]]:
    """The NAVSIM-format navtest table: Human, Constant velocity and one row per model.

    Uses :func:`rtw_drive.evaluate` (the benchmark's own evaluation): each model's deterministic plans
    on the first ``n_scenes`` navtest scenes (all 1,024 when None).
    """
    rows = suite_table(models, suite="navtest", n_scenes=n_scenes)
    return {name: rows[name] for name in (*TABLE_ROWS, *models) if name in rows}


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


def run_demo(config: DemoConfig | None = None, progress_bar: bool = True, verbose: int = 1) -> dict[str, Any]:
    """Run SFT -> Run -> Walk and write the table and figures (see the module docstring).

    Runs with ``config.threads`` torch threads and restores the previous setting afterwards.

    :param config: budgets and hyperparameters (default :class:`DemoConfig`)
    :param progress_bar: show progress bars (SFT epochs, GRPO timesteps)
    :param verbose: print the phases, the evaluations and the final table
    :return: see :func:`_run_demo`
    """
    import torch as th

    config = config or DemoConfig()
    if int(config.threads) < 1:
        raise ValueError(f"threads must be a positive integer, got {config.threads!r}")
    previous = th.get_num_threads()
    th.set_num_threads(int(config.threads))
    try:
        return _run_demo(config, progress_bar=progress_bar, verbose=verbose)
    finally:
        th.set_num_threads(previous)


def _run_demo(config: DemoConfig, progress_bar: bool = True, verbose: int = 1) -> dict[str, Any]:
    """Run SFT -> Run -> Walk and write the table and figures (see the module docstring).

    :param config: budgets and hyperparameters (default :class:`DemoConfig`)
    :param progress_bar: show progress bars (SFT epochs, GRPO timesteps)
    :param verbose: print the phases, the evaluations and the final table
    :return: a summary: ``table`` (rows), ``paths`` (files written), ``timings`` (seconds per phase),
        ``transitions`` (stage switches), ``history`` (the evolution figure's records), ``config``
    """
    import rtw_drive
    import torch as th
    from stable_baselines3.common.logger import configure

    from sb3_rtw import recipes
    from sb3_rtw.grpo import GRPO
    from sb3_rtw.plotting import markdown_table, plot_bev_panels, plot_stage_evolution
    from sb3_rtw.schedule import StageScheduleCallback
    from sb3_rtw.sft import behaviour_cloning, collect_demonstrations
    from sb3_rtw.tb import GroupSpreadCallback, PeriodicEvalCallback, PlanImageCallback, driving_plan_renderer, log_hparams

    out = config.out
    os.makedirs(out, exist_ok=True)
    paths: dict[str, str] = {}
    timings: dict[str, float] = {}
    t_start = time.perf_counter()

    def say(msg: str) -> None:
        if verbose:
            print(f"[demo {time.perf_counter() - t_start:6.1f}s] {msg}", flush=True)

    th.manual_seed(config.seed)
    train_seeds = np.asarray(rtw_drive.suite_seeds("train"))
    navtest_seeds = np.asarray(rtw_drive.suite_seeds("navtest"))
    rl_seeds = train_seeds[: config.rl_scenes]
    eval_seeds = navtest_seeds[: config.eval_scenes]

    # ---------------------------------------------------------------- env and model
    venv = train_subset_env(config.n_envs, rl_seeds)
    policy_kwargs = {**default_policy_kwargs(config.planner), **(config.policy_kwargs or {})}
    model = GRPO(
        PLANNERS[config.planner],
        venv,
        learning_rate=config.learning_rate,
        group_size=config.group_size,
        batch_size=config.batch_size,
        n_epochs=config.n_epochs,
        beta=config.beta,
        policy_kwargs=policy_kwargs,
        tensorboard_log=os.path.join(out, "tb"),
        seed=config.seed,
        verbose=0,
    )
    say(
        f"planner {config.planner} ({type(model.policy).__name__}), "
        f"{sum(p.numel() for p in model.policy.parameters())} parameters"
    )

    # ---------------------------------------------------------------- SFT
    t0 = time.perf_counter()
    demo_seeds = train_seeds[: config.sft_scenes]
    n_val = max(1, len(demo_seeds) // 20)
    obs, actions = collect_demonstrations(rtw_drive.DrivingEnv(suite="train"), demo_seeds, progress_bar=progress_bar)
    sft_logger = configure(os.path.join(out, "tb", "sft"), ["tensorboard"])
    history = behaviour_cloning(
        model,
        obs[n_val:],
        actions[n_val:],
        epochs=config.sft_epochs,
        batch_size=config.sft_batch_size,
        learning_rate=config.sft_learning_rate,
        progress_bar=progress_bar,
        validation=(obs[:n_val], actions[:n_val]),
        seed=config.seed,
        logger=sft_logger,
        l2_dims=2,
    )
    sft_logger.close()
    paths["sft"] = os.path.join(out, "sft.zip")
    model.save(paths["sft"])
    timings["sft"] = time.perf_counter() - t0
    say(f"SFT done: train loss {history['loss'][-1]:.3f}, held-out L2 {history['val_l2'][-1]:.2f} m -> {paths['sft']}")

    # ---------------------------------------------------------------- Run -> Walk
    t0 = time.perf_counter()
    eval_scenes, eval_obs = _subset_observations("navtest", eval_seeds)
    evaluator = SubsetEvaluator(eval_scenes, eval_obs)
    timesteps_per_epoch = len(rl_seeds) * config.group_size
    total_timesteps = (config.run_epochs + config.walk_epochs) * timesteps_per_epoch
    schedule = StageScheduleCallback(
        recipes.run_then_walk(
            run_epochs=config.run_epochs, walk_epochs=config.walk_epochs, delta=config.walk_delta, eta=config.walk_eta
        ),
        save_dir=out,
    )
    evaluation = PeriodicEvalCallback(
        evaluator,
        eval_freq=max(1, timesteps_per_epoch // config.evals_per_epoch),
        timesteps_per_epoch=timesteps_per_epoch,
        stage_fn=lambda m: schedule.current_stage.name,
        verbose=verbose,
    )
    images = PlanImageCallback(driving_plan_renderer(eval_scenes[:2], eval_obs[:2]), every_n_updates=config.image_every)
    model.learn(
        total_timesteps,
        callback=[schedule, evaluation, GroupSpreadCallback(), images],
        progress_bar=progress_bar,
        tb_log_name="run_then_walk",
    )
    timings["run_walk"] = time.perf_counter() - t0
    paths["run_end"] = os.path.join(out, "run_end.zip")
    paths["walk_end"] = os.path.join(out, "walk_end.zip")
    say(f"Run -> Walk done in {timings['run_walk']:.0f}s; stage switches {list(schedule.transitions)}")

    # ---------------------------------------------------------------- tables and figures
    t0 = time.perf_counter()
    models = {
        "SFT": GRPO.load(paths["sft"], device="cpu"),
        "Run": GRPO.load(paths["run_end"], device="cpu"),
        "Walk": GRPO.load(paths["walk_end"], device="cpu"),
    }
    rows = navtest_table(models, n_scenes=config.final_scenes)
    table_md = markdown_table(rows)
    n_final = config.final_scenes or len(navtest_seeds)
    paths["table"] = os.path.join(out, "table.md")
    with open(paths["table"], "w") as f:
        f.write(
            f"navtest ({n_final} scenes), planner {config.planner}, seed {config.seed}; "
            "mean x 100, EPDMS with the human filter\n\n"
        )
        f.write(table_md)
    log_hparams(
        model.logger,
        {**{k: v for k, v in dataclasses.asdict(config).items() if k not in ("policy_kwargs", "out")}},
        {"hparams/navtest_pdms": rows["Walk"]["pdms"], "hparams/navtest_epdms": rows["Walk"].get("epdms", float("nan"))},
        step=model.num_timesteps,
    )

    # the evolution figure: the SFT point at epoch 0, then the in-training evaluations
    records = [dict(r) for r in evaluation.history]
    for record in records:
        record["stage"] = (record.get("stage") or "run").lower()
    if records:
        records[0]["stage"] = "sft"
    transitions = [(name, ts / timesteps_per_epoch) for name, ts in schedule.transitions]
    paths["evolution"] = plot_stage_evolution(
        records,
        os.path.join(out, "evolution.png"),
        transitions=transitions or None,
        title=f"Run-then-Walk ({config.planner}): deterministic plans on {len(eval_seeds)} navtest scenes",
    )

    # bird's-eye panels of the subset scenes where Walk fixes Run, Run fixes SFT and Walk loses to Run (PANEL_PICKS)
    plans = {"Human": np.stack([s.human_plan for s in eval_scenes])}
    plans.update({name: predict_plans(m, eval_obs) for name, m in models.items()})
    scores = {name: score_plans(eval_scenes, p) for name, p in plans.items()}
    chosen, reasons = _pick_panel_scenes({k: v for k, v in scores.items() if k != "Human"}, config.panel_scenes)
    paths["panels"] = plot_bev_panels(
        [eval_scenes[i] for i in chosen],
        {name: p[chosen] for name, p in plans.items()},
        {name: {k: v[chosen] for k, v in s.items()} for name, s in scores.items()},
        os.path.join(out, "panels.png"),
        scene_labels=[f"navtest seed {int(eval_seeds[i])}: {why}" for i, why in zip(chosen, reasons, strict=True)],
    )
    timings["report"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start

    summary = {
        "config": dataclasses.asdict(config),
        "table": rows,
        "paths": paths,
        "timings": timings,
        "transitions": [(name, int(ts)) for name, ts in schedule.transitions],
        "history": records,
        "sft_history": history,
    }
    paths["summary"] = os.path.join(out, "summary.json")
    with open(paths["summary"], "w") as f:
        json.dump(summary, f, indent=2, default=float)
    venv.close()
    if verbose:
        print()
        print(f"navtest ({n_final} scenes), mean x 100:")
        print(table_md)
        walk, run, sft = rows["Walk"]["pdms"], rows["Run"]["pdms"], rows["SFT"]["pdms"]
        verdict = "beats" if walk > max(run, sft) else "does not beat"
        print(f"Walk PDMS {walk:.1f} vs Run {run:.1f} vs SFT {sft:.1f}: Walk {verdict} both")
        for key in ("table", "evolution", "panels", "summary", "sft", "run_end", "walk_end"):
            print(f"  {key:10s} {paths[key]}")
        print(f"  tensorboard --logdir {os.path.join(out, 'tb')}")
        parts = ", ".join(f"{k} {timings[k]:.0f}s" for k in ("sft", "run_walk", "report"))
        print(f"total {timings['total']:.0f}s ({parts})")
    return summary


# ---------------------------------------------------------------------------- sb3-rtw train / eval


def _stage_timesteps(stages: Sequence[Any], timesteps_per_epoch: int) -> int:
    """Total timesteps of a recipe: epochs x timesteps per epoch, or the stage's own timesteps."""
    total = 0
    for stage in stages:
        if getattr(stage, "timesteps", None):
            total += int(stage.timesteps)
        elif getattr(stage, "epochs", None):
            total += int(np.ceil(float(stage.epochs) * timesteps_per_epoch))
        else:
            raise ValueError(f"stage {getattr(stage, 'name', stage)!r} has neither epochs nor timesteps")
    return total


#: the keys ``sb3-rtw train`` reads from a config file (other keys are an error)
CONFIG_KEYS = ("planner", "seed", "out", "env", "sft", "init", "recipe", "grpo", "policy_kwargs", "eval")


def train_recipe(
    config: Mapping[str, Any], recipe: str | None = None, progress_bar: bool = True, verbose: int = 1
) -> dict[str, Any]:
    """``sb3-rtw train``: optional SFT, then a recipe's stages with GRPO on rtw_drive, then a navtest table.

    :param config: the parsed YAML config (see ``configs/*.yaml``): ``planner``, ``seed``, ``out``,
        ``env`` (``n_envs``, ``scenes``: train seeds per epoch), ``sft`` (``scenes``, ``epochs``,
        ``batch_size``, ``learning_rate``; omit to skip SFT), ``init`` (a model zip to start from instead),
        ``recipe`` (``name`` and the recipe function's keyword arguments), ``grpo`` (GRPO keyword
        arguments), ``policy_kwargs``, ``eval`` (``suite``, ``n_scenes``; omit to skip)
    :param recipe: recipe name, overriding ``config["recipe"]["name"]``
    :return: ``paths`` (checkpoints, table), ``transitions`` and ``table`` (when evaluated)
    """
    import rtw_drive
    import torch as th

    from sb3_rtw import recipes
    from sb3_rtw.grpo import GRPO
    from sb3_rtw.plotting import markdown_table
    from sb3_rtw.schedule import StageScheduleCallback
    from sb3_rtw.sft import behaviour_cloning, collect_demonstrations

    unknown = sorted(set(config) - set(CONFIG_KEYS))
    if unknown:
        raise ValueError(f"config: unknown keys {unknown}; allowed: {list(CONFIG_KEYS)}")
    planner = config.get("planner", "gaussian")
    if planner not in PLANNERS:
        raise ValueError(f"planner must be one of {sorted(PLANNERS)}, got {planner!r}")
    seed = int(config.get("seed", 0))
    recipe_kwargs = dict(config.get("recipe") or {})
    name = recipe or recipe_kwargs.pop("name", None)
    recipe_kwargs.pop("name", None)
    if name is None:
        raise ValueError("recipe: give --recipe NAME or recipe.name in the config")
    stages = recipes.get_recipe(name, **recipe_kwargs)  # ValueError for an unknown name, listing the known ones
    out = str(config.get("out", os.path.join("runs", name)))
    os.makedirs(out, exist_ok=True)
    th.manual_seed(seed)

    env_cfg = dict(config.get("env") or {})
    train_seeds = np.asarray(rtw_drive.suite_seeds("train"))
    rl_seeds = train_seeds[: int(env_cfg.get("scenes", len(train_seeds)))]
    venv = train_subset_env(int(env_cfg.get("n_envs", 64)), rl_seeds)
    grpo_kwargs = dict(config.get("grpo") or {})
    paths: dict[str, str] = {}
    if config.get("init"):
        model = GRPO.load(config["init"], env=venv, seed=seed, tensorboard_log=os.path.join(out, "tb"), **grpo_kwargs)
        model.reanchor_reference()
    else:
        policy_kwargs = {**default_policy_kwargs(planner), **dict(config.get("policy_kwargs") or {})}
        model = GRPO(
            PLANNERS[planner],
            venv,
            policy_kwargs=policy_kwargs,
            tensorboard_log=os.path.join(out, "tb"),
            seed=seed,
            **grpo_kwargs,
        )
        if config.get("sft"):
            sft = dict(config["sft"])
            demo_seeds = train_seeds[: int(sft.pop("scenes", len(train_seeds)))]
            obs, actions = collect_demonstrations(rtw_drive.DrivingEnv(suite="train"), demo_seeds, progress_bar=progress_bar)
            behaviour_cloning(model, obs, actions, progress_bar=progress_bar, seed=seed, **sft)
            paths["sft"] = os.path.join(out, "sft.zip")
            model.save(paths["sft"])
    timesteps_per_epoch = len(rl_seeds) * model.group_size
    total = _stage_timesteps(stages, timesteps_per_epoch)
    schedule = StageScheduleCallback(stages, save_dir=out)
    model.learn(total, callback=schedule, progress_bar=progress_bar, tb_log_name=name)
    paths["final"] = os.path.join(out, "final.zip")
    model.save(paths["final"])
    for stage in stages:
        path = os.path.join(out, f"{stage.name}_end.zip")
        if os.path.exists(path):
            paths[f"{stage.name}_end"] = path
    result: dict[str, Any] = {"paths": paths, "transitions": [(n, int(t)) for n, t in schedule.transitions]}
    eval_cfg = config.get("eval")
    if eval_cfg:
        rows = suite_table({name: model}, suite=eval_cfg.get("suite", "navtest"), n_scenes=eval_cfg.get("n_scenes"))
        paths["table"] = os.path.join(out, "table.md")
        with open(paths["table"], "w") as f:
            f.write(markdown_table(rows))
        result["table"] = rows
        if verbose:
            print(markdown_table(rows))
    venv.close()
    if verbose:
        for key, path in paths.items():
            print(f"  {key:10s} {path}")
    return result


def suite_table(models: Mapping[str, Any], suite: str = "navtest", n_scenes: int | None = None) -> dict[str, dict[str, float]]:
    """NAVSIM-format rows on a suite with :func:`rtw_drive.evaluate`: Human, Constant velocity, one per model.

    Each row maps the table's keys (``nc dac ep ttc comfort pdms`` as mean x 100, ``epdms`` with the human
    filter on, as NAVSIM v2 reports it) and the open-loop columns to their values; models plan deterministically.
    """
    import rtw_drive

    rows: dict[str, dict[str, float]] = {}
    for i, (name, model) in enumerate(models.items()):
        result = rtw_drive.evaluate(model, suite=suite, n_scenes=n_scenes, name=name, baselines=i == 0)
        for row_name, row in result.rows.items():
            row = dict(row)
            row["epdms_unfiltered"] = row.get("epdms", float("nan"))
            row["epdms"] = row["epdms_filtered"]
            rows[row_name] = row
    return rows


def evaluate_model(
    path: str, suite: str = "navtest", n_scenes: int | None = None, out: str | None = None
) -> dict[str, dict[str, float]]:
    """``sb3-rtw eval``: the NAVSIM-format table of a saved GRPO model on a suite (printed, optionally written)."""
    from sb3_rtw.grpo import GRPO
    from sb3_rtw.plotting import markdown_table

    if not os.path.exists(path):
        raise FileNotFoundError(f"model: no such file {path!r}")
    model = GRPO.load(path, device="cpu")
    name = os.path.splitext(os.path.basename(path))[0]
    rows = suite_table({name: model}, suite=suite, n_scenes=n_scenes)
    table = markdown_table(rows)
    print(f"{suite} ({n_scenes or 'all'} scenes), mean x 100:")
    print(table)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            f.write(table)
    return rows
