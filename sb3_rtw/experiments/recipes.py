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
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_rtw.experiments.common import PLANNERS, default_policy_kwargs

#: the five recipes, in the order of the tables
RECIPE_NAMES = ("only_run", "only_walk", "walk_and_run", "walk_then_run", "run_then_walk")
#: the recipes Run-then-Walk is compared against (``--baseline-epochs`` runs them longer)
BASELINES = ("only_run", "only_walk", "walk_and_run", "walk_then_run")
#: every row of the table, in order (``<baseline>_<n>ep`` rows follow with ``baseline_epochs``)
ROWS = ("sft", *RECIPE_NAMES, "ppo")
#: display names of the rows
ROW_TITLES = {
    "sft": "SFT",
    "only_run": "Only Run",
    "only_walk": "Only Walk",
    "walk_and_run": "Walk-and-Run",
    "walk_then_run": "Walk-then-Run",
    "run_then_walk": "Run-then-Walk",
    "ppo": "PPO (SB3, PDMS reward)",
}
#: ``--walk-reward`` choices: the Walk safety terms of the paper's ablation -> reward presets
WALK_REWARDS = {"dac": "walk_dac", "dac_nc": "walk", "dac_nc_ttc": "walk_dac_nc_ttc", "released": "walk_released"}
#: the NAVSIM columns of the table (mean x 100)
METRICS = ("nc", "dac", "ep", "ttc", "comfort", "pdms", "epdms")
METRIC_TITLES = {"nc": "NC", "dac": "DAC", "ep": "EP", "ttc": "TTC", "comfort": "C", "pdms": "PDMS", "epdms": "EPDMS"}
#: the share of the budget Run takes in Run-then-Walk and Walk-then-Run (3 of 5 epochs, the paper's setting)
RUN_SHARE = 0.6


@dataclasses.dataclass(frozen=True)
class RecipesConfig:
    """Budgets and hyperparameters of ``sb3-rtw recipes`` (defaults: the full comparison).

    GRPO trains as the paper's release does (:func:`sb3_rtw.recipes.release_grpo_kwargs`: rollouts of
    ``batch_size`` queries x ``group_size`` plans used for ``batch_size * group_size / minibatch_size`` optimizer
    steps, KL weight 1e-3, clipping 0.2 / 0.3, token-mean loss, AdamW with weight decay 1e-2 at a constant learning
    rate of 1e-6, a fresh optimizer at the switch between Run and Walk). The release's learning rate suits rtw_drive's
    Gaussian planner too: from its SFT, 3 epochs of Run at 1e-6 or 3e-6 trade NC for EP as the paper's Run does,
    at 1e-5 they lose PDMS (docs/run_then_walk.md).

    :param planner: ``"gaussian"``, ``"token"`` or ``"diffusion"``
    :param seeds: one SFT checkpoint and one trial of every row per seed
    :param epochs: the total budget of every recipe, in passes over ``rl_scenes`` train scenes
    :param baseline_epochs: also run the four baselines this long (extra rows ``<name>_<n>ep``); None: not
    :param suite: the suite of the final tables and of the curves (``"navtest"`` or ``"navhard"``)
    :param n_scenes: the first scenes of ``suite`` in the final tables (None: all)
    :param curve_scenes: the first scenes of ``suite`` evaluated along training (the figure)
    :param evals_per_epoch: curve points per epoch
    :param walk_reward: the Walk safety terms, a key of :data:`WALK_REWARDS`
    :param delta: the Walk endpoint step in metres
    :param eta: the Walk endpoint decrement per step
    :param beta: the KL weight of every stage
    :param reanchor: anchor the second phase's KL reference to the end of the first (False: the KL ablation,
        the SFT policy stays the reference throughout)
    :param ppo: add the PPO row
    :param rl_scenes: train scenes of one epoch (the first seeds of the train split)
    :param n_envs: sub-envs of the training ``DrivingVecEnv``
    :param group_size: GRPO plans per query
    :param batch_size: GRPO queries per rollout
    :param minibatch_size: plans per optimizer step
    :param n_epochs: passes over each rollout
    :param learning_rate: the learning rate of every stage (constant; the release's 1e-6 by default)
    :param clip_range: the lower clipping epsilon
    :param clip_range_high: the upper clipping epsilon
    :param loss_type: GRPO's ``loss_type``
    :param max_grad_norm: gradient-norm clipping
    :param optimizer: the optimizer's name (:func:`sb3_rtw.policies.resolve_optimizer_class`)
    :param weight_decay: its weight decay
    :param sft_scenes: train scenes whose human plans are cloned (5 % held out)
    :param sft_epochs: SFT epochs (the most, with ``sft_patience``)
    :param sft_batch_size: SFT minibatch size
    :param sft_learning_rate: SFT learning rate (decaying to 0 over the last 30 % of the steps)
    :param sft_patience: SFT early stopping on the held-out L2 error (None: all epochs, the best one kept)
    :param policy_kwargs: extra policy keyword arguments (on top of the demo's network sizes)
    :param threads: torch threads per trial (results depend on it through floating-point reduction order)
    :param out: the output folder
    """

    planner: str = "gaussian"
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    epochs: float = 5.0
    baseline_epochs: float | None = None
    suite: str = "navtest"
    n_scenes: int | None = None
    curve_scenes: int = 256
    evals_per_epoch: int = 1
    walk_reward: str = "dac_nc"
    delta: float = 10.0
    eta: float = 0.2
    beta: float = 1e-3
    reanchor: bool = True
    ppo: bool = True
    rl_scenes: int = 512
    n_envs: int = 64
    group_size: int = 8
    batch_size: int = 128
    minibatch_size: int = 256
    n_epochs: int = 1
    learning_rate: float = 1e-6
    clip_range: float = 0.2
    clip_range_high: float = 0.3
    loss_type: str = "bnpo"
    max_grad_norm: float = 1.0
    optimizer: str = "adamw"
    weight_decay: float = 1e-2
    sft_scenes: int = 4096
    sft_epochs: int = 30
    sft_batch_size: int = 256
    sft_learning_rate: float = 1e-3
    sft_patience: int | None = None
    policy_kwargs: dict[str, Any] | None = None
    threads: int = 1
    out: str = "runs/recipes"

    @classmethod
    def quick(cls, **overrides: Any) -> RecipesConfig:
        """The ``--quick`` budget (under 5 minutes on 2 cores): every row and output, on tiny subsets, 2 seeds."""
        values: dict[str, Any] = dict(
            seeds=(0, 1),
            epochs=2.5,
            n_scenes=64,
            curve_scenes=32,
            rl_scenes=64,
            n_envs=16,
            group_size=4,
            batch_size=16,
            minibatch_size=16,
            sft_scenes=256,
            sft_epochs=8,
            sft_batch_size=64,
        )
        values.update(overrides)
        return cls(**values)

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"planner must be one of {sorted(PLANNERS)}, got {self.planner!r}")
        if self.walk_reward not in WALK_REWARDS:
            raise ValueError(f"walk_reward must be one of {sorted(WALK_REWARDS)}, got {self.walk_reward!r}")
        if self.suite not in ("navtest", "navhard", "train"):
            raise ValueError(f"suite must be one of ['navhard', 'navtest', 'train'], got {self.suite!r}")
        seeds = tuple(int(s) for s in self.seeds)
        if not seeds or len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be distinct integers, at least one, got {self.seeds!r}")
        object.__setattr__(self, "seeds", seeds)
        for name in ("epochs", "delta", "eta", "learning_rate", "clip_range", "clip_range_high", "max_grad_norm"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.baseline_epochs is not None and not self.baseline_epochs > 0:
            raise ValueError(f"baseline_epochs must be a positive number or None, got {self.baseline_epochs!r}")
        for name in ("curve_scenes", "evals_per_epoch", "rl_scenes", "n_envs", "batch_size", "minibatch_size", "n_epochs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        for name in ("sft_scenes", "sft_epochs", "sft_batch_size", "threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if self.sft_scenes < 20:
            raise ValueError(f"sft_scenes must be >= 20 (5 % are held out), got {self.sft_scenes}")
        if self.group_size < 2:
            raise ValueError(f"group_size must be >= 2, got {self.group_size}")
        if self.beta < 0 or self.weight_decay < 0:
            raise ValueError(f"beta and weight_decay must be >= 0, got {self.beta!r}, {self.weight_decay!r}")

    # ------------------------------------------------------------------------------------------- derived
    @property
    def updates_per_epoch(self) -> float:
        """GRPO updates (rollouts) per epoch."""
        return self.rl_scenes / self.batch_size

    def grpo_kwargs(self, planner: str | None = None) -> dict[str, Any]:
        """The keyword arguments of :class:`sb3_rtw.GRPO` (policy keyword arguments included).

        :param planner: another planner than the config's (without the config's ``policy_kwargs``), e.g. the
            Gaussian planner of the PPO row when the comparison's planner is another
        """
        extra = self.policy_kwargs or {} if planner is None or planner == self.planner else {}
        policy_kwargs = {
            **default_policy_kwargs(planner or self.planner),
            "optimizer_class": self.optimizer,
            "optimizer_kwargs": {"weight_decay": self.weight_decay} if self.optimizer.lower() == "adamw" else {},
            **extra,
        }
        return dict(
            group_size=self.group_size,
            batch_size=self.batch_size,
            minibatch_size=self.minibatch_size,
            n_epochs=self.n_epochs,
            learning_rate=self.learning_rate,
            beta=self.beta,
            clip_range=self.clip_range,
            clip_range_high=self.clip_range_high,
            loss_type=self.loss_type,
            max_grad_norm=self.max_grad_norm,
            policy_kwargs=policy_kwargs,
        )

    def stages(self, recipe: str, epochs: float) -> list[Any]:
        """The stages of ``recipe`` at a total budget of ``epochs``, split in whole updates (module docstring)."""
        from sb3_rtw import recipes

        walk_reward = WALK_REWARDS[self.walk_reward]
        per_epoch = self.updates_per_epoch
        total = max(1, round(epochs * per_epoch))
        n_run = min(total - 1, max(1, round(RUN_SHARE * total))) if total > 1 else 1
        run_epochs, walk_epochs = n_run / per_epoch, (total - n_run) / per_epoch
        walk = dict(delta=self.delta, eta=self.eta)
        if recipe == "run_then_walk":
            if total < 2:
                raise ValueError(f"epochs: Run-then-Walk needs at least 2 updates, got a budget of {total}")
            return recipes.run_then_walk(run_epochs, walk_epochs, walk_reward=walk_reward, reanchor=self.reanchor, **walk)
        if recipe == "walk_then_run":
            n_walk = total - n_run
            parts = [n_walk // 3 + (1 if i < n_walk % 3 else 0) for i in range(3)]
            deltas = [d for d, part in zip((self.delta / 4, self.delta / 2, self.delta), parts, strict=True) if part]
            return recipes.walk_then_run(
                [part / per_epoch for part in parts if part],
                run_epochs,
                deltas=deltas,
                eta=self.eta,
                walk_reward=walk_reward,
                reanchor=self.reanchor,
            )
        length = total / per_epoch
        if recipe == "only_run":
            return recipes.only_run(length)
        if recipe == "only_walk":
            return recipes.only_walk(length, walk_reward=walk_reward, **walk)
        if recipe == "walk_and_run":
            return recipes.walk_and_run(length, walk_reward=walk_reward, **walk)
        raise ValueError(f"recipe must be one of {RECIPE_NAMES}, got {recipe!r}")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able copy (the ``config`` of recipes.json)."""
        data = dataclasses.asdict(self)
        data["seeds"] = list(self.seeds)
        return data


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    """One trial: a row of the table for one seed (picklable; :func:`run_trial` is a pure function of it).

    :param row: ``"sft"``, a recipe name, ``"ppo"``, or ``"<baseline>_<n>ep"`` for a longer baseline
    :param seed: the seed of the trial (and of its SFT checkpoint)
    :param config: the comparison's configuration
    :param recipe: the recipe a recipe row trains (None for ``sft`` and ``ppo``)
    :param epochs: the budget in epochs (0 for ``sft``)
    :param init: the SFT checkpoint the trial starts from (None for ``sft``)
    :param progress_bar: show this trial's progress bars (SFT epochs, training timesteps)
    """

    row: str
    seed: int
    config: RecipesConfig
    recipe: str | None = None
    epochs: float = 0.0
    init: str | None = None
    progress_bar: bool = False

    @property
    def out(self) -> str:
        """The trial's folder."""
        return os.path.join(self.config.out, f"seed_{self.seed}", self.row)

    def key(self) -> str:
        """A digest of everything that decides the trial's result (a stored result is reused when it matches).

        An SFT trial depends on the planner, the policy and the SFT settings (and what it is evaluated on); every
        other trial on the whole configuration and on its seed's SFT trial.
        """
        config = self.config.to_dict()
        if self.row == "sft":
            data: dict[str, Any] = {k: config[k] for k in SFT_FIELDS}
        else:
            data = {k: v for k, v in config.items() if k not in ("seeds", "out", "baseline_epochs", "ppo")}
            data["sft"] = TrialSpec("sft", self.seed, self.config).key()
        data.update(row=self.row, seed=self.seed, recipe=self.recipe, epochs=self.epochs, init=self.init)
        return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


#: the settings an SFT trial depends on
SFT_FIELDS = (
    "planner",
    "policy_kwargs",
    "optimizer",
    "weight_decay",
    "sft_scenes",
    "sft_epochs",
    "sft_batch_size",
    "sft_learning_rate",
    "sft_patience",
    "threads",
    "suite",
    "n_scenes",
    "curve_scenes",
)


def sft_path(config: RecipesConfig, seed: int) -> str:
    """The SFT checkpoint of ``seed``."""
    return os.path.join(config.out, f"seed_{seed}", "sft", "sft.zip")


def trial_specs(config: RecipesConfig, progress_bar: bool = False) -> tuple[list[TrialSpec], list[TrialSpec]]:
    """The SFT trials (one per seed) and the trials that start from them (every row, every seed)."""
    sft = [TrialSpec("sft", seed, config, progress_bar=progress_bar) for seed in config.seeds]
    rest: list[TrialSpec] = []
    for seed in config.seeds:
        init = sft_path(config, seed)
        for recipe in RECIPE_NAMES:
            rest.append(TrialSpec(recipe, seed, config, recipe, config.epochs, init, progress_bar))
        if config.baseline_epochs is not None and config.baseline_epochs != config.epochs:
            for recipe in BASELINES:
                row = f"{recipe}_{_epochs_label(config.baseline_epochs)}ep"
                rest.append(TrialSpec(row, seed, config, recipe, config.baseline_epochs, init, progress_bar))
        if config.ppo:
            rest.append(TrialSpec("ppo", seed, config, None, config.epochs, init, progress_bar))
    return sft, rest


def _epochs_label(epochs: float) -> str:
    return f"{epochs:g}".replace(".", "_")


# ------------------------------------------------------------------------------------------------- trials


class CurveCallback(BaseCallback):
    """Evaluates a model on the fixed curve subset at the start, every ``1 / evals_per_epoch`` epoch (between
    updates, after the update of the last rollout) and at the end; :attr:`points` are ``{"epoch", **metrics}``.

    :param evaluate: called with the model, returns a flat mapping of metrics
    :param timesteps_per_epoch: env steps of one epoch
    :param evals_per_epoch: points per epoch
    """

    def __init__(self, evaluate: Callable[[Any], Mapping[str, float]], timesteps_per_epoch: int, evals_per_epoch: int):
        super().__init__()
        self.evaluate = evaluate
        self.timesteps_per_epoch = timesteps_per_epoch
        self.every = timesteps_per_epoch / evals_per_epoch
        self.points: list[dict[str, float]] = []
        self._next = 0.0

    def _record(self) -> None:
        epoch = self.model.num_timesteps / self.timesteps_per_epoch
        if self.points and abs(self.points[-1]["epoch"] - epoch) < 1e-9:
            return
        self.points.append({"epoch": epoch, **{k: float(v) for k, v in self.evaluate(self.model).items()}})

    def _on_training_start(self) -> None:
        self._record()
        self._next = self.model.num_timesteps + self.every

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self._next - 1e-9:
            self._record()
            while self._next <= self.model.num_timesteps + 1e-9:
                self._next += self.every

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self._record()


class RescaledPPO:
    """An SB3 PPO trained on a :class:`VecRescaleAction` env, planning in env units (``predict`` as SB3's).

    :param model: the PPO model (actions in ``[-1, 1]``)
    :param low: the env's action low bound
    :param high: the env's action high bound
    """

    def __init__(self, model: Any, low: np.ndarray, high: np.ndarray):
        self.model = model
        self.policy = model.policy
        self.observation_space = model.observation_space
        self.low, self.high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        from gymnasium import spaces

        self.action_space = spaces.Box(self.low.astype(np.float32), self.high.astype(np.float32))

    def predict(self, observation: Any, deterministic: bool = True, **kwargs: Any) -> tuple[np.ndarray, Any]:
        action, state = self.model.predict(observation, deterministic=deterministic, **kwargs)
        return rescale_action(action, self.low, self.high), state


def rescale_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map actions from ``[-1, 1]`` (clipped) onto ``[low, high]``."""
    return low + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (high - low)


def vec_rescale_action(venv: Any) -> Any:
    """``venv`` acting in ``[-1, 1]`` (SB3's advice for Box actions): actions are mapped onto its Box before a step."""
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class VecRescaleAction(VecEnvWrapper):
        def __init__(self, venv: Any):
            low, high = venv.action_space.low, venv.action_space.high
            super().__init__(venv, action_space=spaces.Box(-1.0, 1.0, low.shape, np.float32))
            self.low, self.high = np.asarray(low, np.float64), np.asarray(high, np.float64)

        def step_async(self, actions: np.ndarray) -> None:
            self.venv.step_async(rescale_action(actions, self.low, self.high).astype(np.float32))

        def step_wait(self) -> Any:
            return self.venv.step_wait()

        def reset(self) -> Any:
            return self.venv.reset()

    return VecRescaleAction(venv)


def run_trial(spec: TrialSpec) -> dict[str, Any]:
    """Run one trial and return its result (see the module docstring); writes ``<spec.out>/result.json``.

    :return: ``row``, ``seed``, ``epochs``, ``metrics`` (the NAVSIM columns on the suite, mean x 100), ``curve``
        (``[{"epoch", **metrics}]`` on the curve subset), ``transitions`` (stage switches, in epochs), ``seconds``,
        ``key`` (:meth:`TrialSpec.key`) and, for ``sft``, ``checkpoint`` and the SFT ``history``
    """
    import torch as th

    previous = th.get_num_threads()
    th.set_num_threads(int(spec.config.threads))
    try:
        start = time.perf_counter()
        if spec.row == "sft":
            result = _sft_trial(spec)
        elif spec.row == "ppo":
            result = _ppo_trial(spec)
        else:
            result = _recipe_trial(spec)
        result.update(row=spec.row, seed=spec.seed, epochs=spec.epochs, key=spec.key())
        result["seconds"] = time.perf_counter() - start
    finally:
        th.set_num_threads(previous)
    _write_json(os.path.join(spec.out, "result.json"), result)
    return result


def _curve_evaluator(config: RecipesConfig) -> Callable[[Any], dict[str, float]]:
    import rtw_drive

    from sb3_rtw.experiments.evaluation import SubsetEvaluator, subset_observations

    seeds = np.asarray(rtw_drive.suite_seeds(config.suite))[: config.curve_scenes]
    return SubsetEvaluator(*subset_observations(config.suite, seeds))


def _final_metrics(planner: Any, config: RecipesConfig, name: str) -> dict[str, float]:
    """The NAVSIM columns of ``planner`` on the suite (mean x 100, EPDMS with the human filter)."""
    import rtw_drive

    result = rtw_drive.evaluate(planner, suite=config.suite, n_scenes=config.n_scenes, name=name, baselines=False)
    row = dict(result.rows[name])
    row["epdms"] = row.get("epdms_filtered", row.get("epdms"))
    return {key: float(row[key]) for key in METRICS}


def _train_env(config: RecipesConfig) -> Any:
    import rtw_drive

    from sb3_rtw.experiments.common import train_subset_env

    return train_subset_env(config.n_envs, np.asarray(rtw_drive.suite_seeds("train"))[: config.rl_scenes])


def _sft_model(config: RecipesConfig, planner: str, seed: int, venv: Any, progress_bar: bool) -> tuple[Any, dict]:
    """A GRPO model of ``planner`` cloned from the train split's human plans (the comparison's SFT)."""
    import rtw_drive
    import torch as th

    from sb3_rtw.grpo import GRPO
    from sb3_rtw.sft import behaviour_cloning, collect_demonstrations

    th.manual_seed(seed)
    kwargs = config.grpo_kwargs(planner)
    model = GRPO(PLANNERS[planner], venv, seed=seed, **kwargs)
    seeds = np.asarray(rtw_drive.suite_seeds("train"))[: config.sft_scenes]
    obs, actions = collect_demonstrations(rtw_drive.DrivingEnv(suite="train"), seeds, progress_bar=progress_bar)
    n_val = max(1, len(seeds) // 20)
    history = behaviour_cloning(
        model,
        obs[n_val:],
        actions[n_val:],
        epochs=config.sft_epochs,
        batch_size=config.sft_batch_size,
        learning_rate=config.sft_learning_rate,
        progress_bar=progress_bar,
        validation=(obs[:n_val], actions[:n_val]),
        seed=seed,
        l2_dims=2,
        early_stopping=config.sft_patience,
    )
    return model, history


def _sft_trial(spec: TrialSpec) -> dict[str, Any]:
    config = spec.config
    venv = _train_env(config)
    model, history = _sft_model(config, config.planner, spec.seed, venv, spec.progress_bar)
    path = sft_path(config, spec.seed)
    model.save(path)
    curve = [{"epoch": 0.0, **_curve_evaluator(config)(model)}]
    metrics = _final_metrics(model, config, "sft")
    venv.close()
    keep = ("best_epoch", "epochs_run")
    return {
        "metrics": metrics,
        "curve": curve,
        "transitions": [],
        "checkpoint": path,
        "history": {k: history[k] for k in keep if k in history} | {"val_l2": history.get("val_l2", [])},
    }


def _recipe_trial(spec: TrialSpec) -> dict[str, Any]:
    from sb3_rtw.grpo import GRPO
    from sb3_rtw.schedule import StageScheduleCallback
    from sb3_rtw.stages import schedule_timesteps

    config = spec.config
    assert spec.recipe is not None and spec.init is not None
    venv = _train_env(config)
    # the SFT zip holds the policy (and its optimizer class); the rest of GRPO's settings come from the config
    overrides = {k: v for k, v in config.grpo_kwargs().items() if k != "policy_kwargs"}
    model = GRPO.load(spec.init, env=venv, device="cpu", **overrides)
    stages = config.stages(spec.recipe, spec.epochs)
    total = schedule_timesteps(stages, config.rl_scenes, model.group_size, model.batch_size)
    schedule = StageScheduleCallback(stages, save_dir=spec.out, min_safe_support=0.0)
    per_epoch = config.rl_scenes * model.group_size
    curve = CurveCallback(_curve_evaluator(config), per_epoch, config.evals_per_epoch)
    model.learn(total, callback=[schedule, curve], progress_bar=spec.progress_bar, tb_log_name=spec.row)
    model.save(os.path.join(spec.out, "final.zip"))
    metrics = _final_metrics(model, config, spec.row)
    venv.close()
    transitions = [(name, step / per_epoch) for name, step in schedule.transitions]
    return {"metrics": metrics, "curve": curve.points, "transitions": transitions}


def ppo_from_planner(policy: Any, venv: Any, config: RecipesConfig, seed: int) -> Any:
    """SB3 ``PPO`` (``MlpPolicy``) whose actor is a Gaussian planner's mean network, on ``venv`` acting in [-1, 1].

    The actor's weights (the MLP and the mean layer) are copied from ``policy`` (a :class:`RunWalkPolicy` with
    ``action_scale="box"``: its raw units are PPO's [-1, 1] actions); PPO's diagonal Gaussian gets the policy's
    per-entry marginal standard deviations; the critic starts fresh. One rollout holds as many plans as a GRPO
    rollout (``batch_size * group_size``), used for the same number of optimizer steps of ``minibatch_size``
    plans; learning rate, clipping and gradient clipping as GRPO's; everything else SB3's defaults.
    """
    import torch as th
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    if getattr(policy, "action_scale", None) != "box" or not getattr(policy, "is_continuous", False):
        raise ValueError("ppo_from_planner needs a RunWalkPolicy with action_scale='box' (raw units = PPO's [-1, 1])")
    rollout = config.batch_size * config.group_size
    n_steps = max(1, rollout // venv.num_envs)
    model = PPO(
        "MlpPolicy",
        vec_rescale_action(venv),
        learning_rate=config.learning_rate,
        n_steps=n_steps,
        batch_size=config.minibatch_size,
        n_epochs=config.n_epochs,
        gamma=1.0,
        gae_lambda=1.0,
        clip_range=config.clip_range,
        max_grad_norm=config.max_grad_norm,
        policy_kwargs=dict(
            net_arch=dict(pi=list(policy.net_arch), vf=list(policy.net_arch)), activation_fn=policy.activation_fn
        ),
        seed=seed,
        device="cpu",
    )
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default logger would make an empty temp folder
    actor = model.policy
    with th.no_grad():
        for i, layer in enumerate(policy.latent_pi):
            if isinstance(layer, th.nn.Linear):
                actor.mlp_extractor.policy_net[i].load_state_dict(layer.state_dict())
        actor.action_net.load_state_dict(policy.action_net.state_dict())
        obs = th.zeros((1, *policy.observation_space.shape))
        marginal = policy.distribution(obs).variance.reshape(-1) if policy.noise_kind == "smooth" else None
        std = marginal.sqrt() if marginal is not None else policy.log_std.exp()
        if policy.noise_kind == "smooth":  # (coords, steps) -> the flattened (steps, coords) order of PPO's actions
            std = std.reshape(policy.raw_shape[1], policy.raw_shape[0]).T.reshape(-1)
        actor.log_std.copy_(std.log())
    return model


def _ppo_trial(spec: TrialSpec) -> dict[str, Any]:
    from sb3_rtw.grpo import GRPO

    config = spec.config
    venv = _train_env(config)
    if config.planner == "gaussian":
        sft = GRPO.load(spec.init, device="cpu")
    else:  # PPO plans with a Gaussian: its own SFT, with the same settings and seed
        sft, _ = _sft_model(config, "gaussian", spec.seed, venv, spec.progress_bar)
    model = ppo_from_planner(sft.policy, venv, config, spec.seed)
    low, high = venv.action_space.low, venv.action_space.high
    planner = RescaledPPO(model, low, high)
    evaluate = _curve_evaluator(config)
    per_epoch = config.rl_scenes * config.group_size
    curve = CurveCallback(lambda _model: evaluate(planner), per_epoch, config.evals_per_epoch)
    model.learn(round(spec.epochs * per_epoch), callback=curve, progress_bar=spec.progress_bar, tb_log_name="ppo")
    os.makedirs(spec.out, exist_ok=True)
    model.save(os.path.join(spec.out, "ppo.zip"))
    metrics = _final_metrics(planner, config, "ppo")
    venv.close()
    return {"metrics": metrics, "curve": curve.points, "transitions": []}


# --------------------------------------------------------------------------------------------- execution


def _stored_result(spec: TrialSpec) -> dict[str, Any] | None:
    path = os.path.join(spec.out, "result.json")
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            result = json.load(f)
    except (OSError, ValueError):
        return None
    if result.get("key") != spec.key():
        return None
    if spec.row == "sft" and not os.path.exists(result.get("checkpoint", "")):
        return None
    return result


def run_trials(
    specs: Sequence[TrialSpec],
    executor: Any = None,
    progress_bar: bool = True,
    reuse: bool = True,
    desc: str = "trials",
) -> list[dict[str, Any]]:
    """Run trials and return their results in the order of ``specs``.

    :param specs: the trials
    :param executor: None runs them one after another in this process; otherwise any object with
        ``submit(fn, *args) -> future`` whose futures have ``result()`` (a ``concurrent.futures`` executor, e.g.
        ``ProcessPoolExecutor``; a wrapper of Ray tasks), which runs :func:`run_trial` on each spec
    :param progress_bar: a progress bar over the trials
    :param reuse: reuse a trial's stored ``result.json`` when its key matches the spec's (a re-run only runs what
        is missing or changed)
    :param desc: the progress bar's label
    """
    from tqdm.auto import tqdm

    results: list[dict[str, Any] | None] = [None] * len(specs)
    todo = []
    for i, spec in enumerate(specs):
        stored = _stored_result(spec) if reuse else None
        if stored is not None:
            results[i] = stored
        else:
            todo.append(i)
    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc=desc, unit="trial", disable=not progress_bar)
    if executor is None:
        for i in todo:
            bar.set_postfix(row=specs[i].row, seed=specs[i].seed)
            results[i] = run_trial(specs[i])
            bar.update(1)
    else:
        futures: dict[int, Future] = {i: executor.submit(run_trial, specs[i]) for i in todo}
        pending = dict(futures)
        while pending:
            for i, future in list(pending.items()):
                if future.done() if hasattr(future, "done") else True:
                    results[i] = future.result()
                    del pending[i]
                    bar.update(1)
            if pending:
                time.sleep(0.2)
    bar.close()
    return [r for r in results if r is not None]


def run_recipes(config: RecipesConfig, executor: Any = None, progress_bar: bool = True, verbose: int = 1) -> dict[str, Any]:
    """``sb3-rtw recipes``: every trial, then recipes.md, recipes.json and recipes.png in ``config.out``.

    :param config: the comparison
    :param executor: see :func:`run_trials` (None: in this process, with every trial's own progress bars)
    :param progress_bar: progress bars (over trials; inside trials too when run in this process)
    :param verbose: print the table and the paths
    :return: the summary written to recipes.json, plus ``paths``
    """
    os.makedirs(config.out, exist_ok=True)
    inner = progress_bar and executor is None
    sft_specs, other_specs = trial_specs(config, progress_bar=inner)
    results = run_trials(sft_specs, executor, progress_bar, desc="SFT")
    results += run_trials(other_specs, executor, progress_bar, desc="recipes")
    summary = summarize(results, config)
    paths = {
        "json": os.path.join(config.out, "recipes.json"),
        "markdown": os.path.join(config.out, "recipes.md"),
        "figure": os.path.join(config.out, "recipes.png"),
    }
    _write_json(paths["json"], summary)
    markdown = recipes_markdown(summary)
    _write_text(paths["markdown"], markdown)
    plot_recipe_curves(summary, paths["figure"])
    if verbose:
        print(markdown)
        for name, path in paths.items():
            print(f"  {name:9s} {path}")
    return {**summary, "paths": paths}


# ---------------------------------------------------------------------------------------------- statistics


def mean_ci95(values: Iterable[float]) -> tuple[float, float | None]:
    """The mean and the half-width of its 95 % t-interval (None for fewer than two values)."""
    from scipy import stats

    x = np.asarray(list(values), dtype=np.float64)
    if len(x) == 0:
        return float("nan"), None
    if len(x) < 2:
        return float(x.mean()), None
    return float(x.mean()), float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))


def _stat(per_seed: Mapping[int, float]) -> dict[str, Any]:
    mean, ci = mean_ci95(per_seed.values())
    return {"mean": mean, "ci95": ci, "per_seed": {str(k): float(v) for k, v in sorted(per_seed.items())}}


def summarize(results: Sequence[Mapping[str, Any]], config: RecipesConfig) -> dict[str, Any]:
    """The recipes.json summary of trial results: per row and metric the mean, 95 % interval and per-seed values;
    the paired differences of Run-then-Walk against every row; mean curves; epochs to the best baseline."""
    by_row: dict[str, dict[int, Mapping[str, Any]]] = {}
    for result in results:
        by_row.setdefault(str(result["row"]), {})[int(result["seed"])] = result
    order = [r for r in ROWS if r in by_row] + sorted(r for r in by_row if r not in ROWS)
    table = {row: {m: _stat({s: r["metrics"][m] for s, r in by_row[row].items()}) for m in METRICS} for row in order}
    paired: dict[str, dict[str, Any]] = {}
    if "run_then_walk" in by_row:
        reference = by_row["run_then_walk"]
        for row in order:
            if row == "run_then_walk":
                continue
            seeds = sorted(set(reference) & set(by_row[row]))
            paired[row] = {
                m: _stat({s: reference[s]["metrics"][m] - by_row[row][s]["metrics"][m] for s in seeds}) for m in METRICS
            }
    curves = {row: _mean_curve([r["curve"] for r in by_row[row].values()]) for row in order}
    changes = {row: _mean_curve([_change(r["curve"]) for r in by_row[row].values()]) for row in order}
    return {
        "recipes": table,
        "paired": paired,
        "curves": curves,
        "curve_changes": changes,
        "epochs_to_best_baseline": epochs_to_best_baseline(curves),
        "transitions": {row: next(iter(by_row[row].values())).get("transitions", []) for row in order},
        "seconds": {row: float(np.mean([r.get("seconds", 0.0) for r in by_row[row].values()])) for row in order},
        "config": config.to_dict(),
    }


def _change(curve: Sequence[Mapping[str, float]]) -> list[dict[str, float]]:
    """A trial's curve minus its first point (the SFT checkpoint it starts from): what training changed."""
    if not curve:
        return []
    first = curve[0]
    return [{k: (v if k == "epoch" else v - first[k]) for k, v in point.items() if k in first} for point in curve]


def _mean_curve(curves: Sequence[Sequence[Mapping[str, float]]]) -> list[dict[str, Any]]:
    """Per epoch point (matched by epoch), the mean and 95 % interval of every metric over seeds."""
    points: dict[float, list[Mapping[str, float]]] = {}
    for curve in curves:
        for point in curve:
            points.setdefault(round(float(point["epoch"]), 6), []).append(point)
    out = []
    for epoch in sorted(points):
        entry: dict[str, Any] = {"epoch": epoch, "n": len(points[epoch])}
        for key in points[epoch][0]:
            if key != "epoch":
                mean, ci = mean_ci95(p[key] for p in points[epoch] if key in p)
                entry[key], entry[f"{key}_ci95"] = mean, ci
        out.append(entry)
    return out


def epochs_to_best_baseline(curves: Mapping[str, Sequence[Mapping[str, Any]]], metric: str = "pdms") -> dict[str, Any]:
    """The paper's Fig. 1 reading: the best baseline's final ``metric`` on the curve subset, and the first epoch at
    which Run-then-Walk's mean curve reaches it (linearly interpolated between points; None if it never does)."""
    finals = {row: curve[-1][metric] for row, curve in curves.items() if curve and _baseline_of(row) and metric in curve[-1]}
    if not finals or "run_then_walk" not in curves:
        return {"metric": metric, "baseline": None, "value": None, "run_then_walk_epochs": None}
    best = max(finals, key=finals.get)
    target = finals[best]
    reached = None
    curve = curves["run_then_walk"]
    for before, after in itertools.pairwise(curve):
        if after[metric] >= target:
            if before[metric] >= target:
                reached = before["epoch"]
            else:
                share = (target - before[metric]) / (after[metric] - before[metric])
                reached = before["epoch"] + share * (after["epoch"] - before["epoch"])
            break
    if reached is None and curve and curve[0][metric] >= target:
        reached = curve[0]["epoch"]
    return {
        "metric": metric,
        "baseline": best,
        "baseline_epochs": curves[best][-1]["epoch"],
        "value": target,
        "run_then_walk_epochs": reached,
    }


def _baseline_of(row: str) -> str | None:
    """The baseline recipe a row trains (``only_run_10ep`` -> ``only_run``), or None (sft, ppo, Run-then-Walk)."""
    for name in BASELINES:
        if row == name or row.startswith(f"{name}_"):
            return name
    return None


def _title(row: str) -> str:
    base = _baseline_of(row)
    if base is not None and row != base:
        return f"{ROW_TITLES[base]} ({row[len(base) + 1 : -2].replace('_', '.')} ep)"
    return ROW_TITLES.get(row, row)


def _cell(stat: Mapping[str, Any], signed: bool = False) -> str:
    fmt = "{:+.1f}" if signed else "{:.1f}"
    text = fmt.format(stat["mean"])
    return text if stat["ci95"] is None else f"{text} ± {stat['ci95']:.1f}"


def recipes_markdown(summary: Mapping[str, Any]) -> str:
    """recipes.md: the table (mean ± 95 % interval over seeds), the paired differences, the Fig. 1 reading."""
    config = summary["config"]
    seeds = config["seeds"]
    lines = [
        f"# Recipes on rtw_drive: {config['planner']} planner, {len(seeds)} seeds ({', '.join(map(str, seeds))})",
        "",
        f"{config['suite']} ({config['n_scenes'] or 'all'} scenes), mean x 100 ± the 95 % t-interval over seeds; every "
        f"recipe from the same SFT checkpoint per seed, at {config['epochs']:g} epochs of {config['rl_scenes']} train "
        f"scenes x {config['group_size']} plans (Walk reward {config['walk_reward']}, delta {config['delta']:g} m, "
        f"eta {config['eta']:g}, KL weight {config['beta']:g}{', no re-anchoring' if not config['reanchor'] else ''}).",
        "",
        "| Method | " + " | ".join(METRIC_TITLES[m] for m in METRICS) + " |",
        "|:---|" + "---:|" * len(METRICS),
    ]
    for row, stats in summary["recipes"].items():
        lines.append(f"| {_title(row)} | " + " | ".join(_cell(stats[m]) for m in METRICS) + " |")
    if summary["paired"]:
        lines += [
            "",
            "Run-then-Walk minus each row, paired by seed (mean ± 95 % interval of the per-seed differences; an "
            "interval that excludes 0 is a difference larger than the seed-to-seed noise):",
            "",
            "| Run-then-Walk minus | " + " | ".join(METRIC_TITLES[m] for m in METRICS) + " |",
            "|:---|" + "---:|" * len(METRICS),
        ]
        for row, stats in summary["paired"].items():
            lines.append(f"| {_title(row)} | " + " | ".join(_cell(stats[m], signed=True) for m in METRICS) + " |")
    reach = summary["epochs_to_best_baseline"]
    if reach["baseline"] is not None:
        got = reach["run_then_walk_epochs"]
        lines += [
            "",
            f"Fig. 1 reading (curve subset: the first {config['curve_scenes']} {config['suite']} scenes): the best "
            f"baseline, {_title(reach['baseline'])}, ends at PDMS {reach['value']:.1f} after "
            f"{reach['baseline_epochs']:g} epochs; Run-then-Walk "
            + (f"reaches it after {got:.2f} epochs." if got is not None else "does not reach it within its budget."),
        ]
    lines.append("")
    return "\n".join(lines)


def plot_recipe_curves(summary: Mapping[str, Any], path: str, metrics: Sequence[str] = ("pdms", "ep", "nc")) -> str:
    """recipes.png, the paper's Fig. 1: ``metrics`` against epoch for every row. Top: the mean over seeds, the best
    baseline's final PDMS (dotted) and the epoch at which Run-then-Walk reaches it. Bottom: the change from each
    seed's SFT checkpoint, mean and 95 % band over seeds (the seeds' own levels, which differ more than the recipes
    do, cancel there)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reach = summary["epochs_to_best_baseline"]
    fig, axes = plt.subplots(2, len(metrics), figsize=(5 * len(metrics), 7.5), squeeze=False, sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    panels = ((summary["curves"], False), (summary.get("curve_changes", {}), True))
    for row_axes, (curves, band) in zip(axes, panels, strict=True):
        for ax, metric in zip(row_axes, metrics, strict=True):
            for i, (row, curve) in enumerate(curves.items()):
                if row == "sft" or not curve:
                    continue
                epochs = np.array([p["epoch"] for p in curve])
                mean = np.array([p.get(metric, np.nan) for p in curve])
                style = dict(lw=2.5) if row == "run_then_walk" else dict(lw=1.3, ls="--" if row == "ppo" else "-")
                ax.plot(epochs, mean, label=_title(row), color=colors[i % len(colors)], **style)
                if band:
                    ci = np.array([p.get(f"{metric}_ci95") or 0.0 for p in curve])
                    ax.fill_between(epochs, mean - ci, mean + ci, color=colors[i % len(colors)], alpha=0.12)
            name = METRIC_TITLES.get(metric, metric)
            if band:
                ax.axhline(0.0, color="k", lw=0.8)
                ax.set_title(f"{name}: change from SFT (95 % band over seeds)", fontsize=9)
                ax.set_xlabel("epoch")
            else:
                ax.set_title(name)
                if metric == reach["metric"] and reach["value"] is not None:
                    ax.axhline(reach["value"], color="k", ls=":", lw=1)
                    if reach["run_then_walk_epochs"] is not None:
                        ax.axvline(reach["run_then_walk_epochs"], color="k", ls=":", lw=1)
                        ax.set_title(
                            f"{name}: Run-then-Walk reaches the best baseline's final value at epoch "
                            f"{reach['run_then_walk_epochs']:.1f}",
                            fontsize=9,
                        )
            ax.set_ylabel(f"{name} (x 100)")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    config = summary["config"]
    fig.suptitle(
        f"{config['planner']} planner, mean over {len(config['seeds'])} seeds, first {config['curve_scenes']} "
        f"{config['suite']} scenes",
        fontsize=10,
    )
    fig.tight_layout()
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=".recipes.", suffix=".png", dir=directory)
    os.close(handle)
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def _write_text(path: str, text: str) -> None:
    """Write ``text`` atomically (a temporary file in the same folder, then ``os.replace``)."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", dir=directory)
    try:
        with os.fdopen(handle, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _write_json(path: str, data: Any) -> None:
    _write_text(path, json.dumps(data, indent=2, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return str(value)


__all__ = [
    "BASELINES",
    "RECIPE_NAMES",
    "ROWS",
    "WALK_REWARDS",
    "RecipesConfig",
    "TrialSpec",
    "epochs_to_best_baseline",
    "mean_ci95",
    "ppo_from_planner",
    "recipes_markdown",
    "run_recipes",
    "run_trial",
    "run_trials",
    "summarize",
    "trial_specs",
]
