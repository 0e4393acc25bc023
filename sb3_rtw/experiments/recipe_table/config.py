"""The recipe comparison's settings: :class:`RecipesConfig`, the rows, and one :class:`TrialSpec` per trial."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from typing import Any

from sb3_rtw.experiments.common import PLANNERS, default_policy_kwargs

#: the five recipes of the default table, in the order of the tables (Walk-and-Run: its ``walk_and_run`` reading)
RECIPE_NAMES = ("only_run", "only_walk", "walk_and_run", "walk_then_run", "run_then_walk")
#: every recipe a row can train: the five, and Walk-and-Run's mixed-reward reading (``walk_and_run="mixed"``)
ALL_RECIPES = (*RECIPE_NAMES[:3], "walk_and_run_mixed", *RECIPE_NAMES[3:])
#: the recipes Run-then-Walk is compared against (``--baseline-epochs`` runs them longer)
BASELINES = ("only_run", "only_walk", "walk_and_run", "walk_and_run_mixed", "walk_then_run")
#: every row of the table, in order (``<baseline>_<n>ep`` rows follow with ``baseline_epochs``)
ROWS = ("sft", *ALL_RECIPES, "ppo")
#: display names of the rows
ROW_TITLES = {
    "sft": "SFT",
    "only_run": "Only Run",
    "only_walk": "Only Walk",
    "walk_and_run": "Walk-and-Run (alternating)",
    "walk_and_run_mixed": "Walk-and-Run (mixed reward, ≈ Only Run by construction)",
    "walk_then_run": "Walk-then-Run",
    "run_then_walk": "Run-then-Walk",
    "ppo": "PPO (SB3, PDMS reward)",
}
#: ``--walk-and-run`` choices: which reading(s) of Walk-and-Run the table has (docs/run_then_walk.md)
WALK_AND_RUN_READINGS = {
    "alternate": ("walk_and_run",),
    "mixed": ("walk_and_run_mixed",),
    "both": ("walk_and_run", "walk_and_run_mixed"),
}
#: ``--protocol`` choices
PROTOCOLS = ("equal", "paper")
#: ``--run-stop`` choices
RUN_STOPS = ("fixed", "plateau")
#: the paper protocol's budgets in epochs (its Table 5 reading): Only Run is Run-then-Walk's 3-epoch Run phase,
#: the other baselines the 10-epoch baseline of its Table 1, Run-then-Walk 3 + 2
PAPER_EPOCHS = {
    "only_run": 3.0,
    "only_walk": 10.0,
    "walk_and_run": 10.0,
    "walk_and_run_mixed": 10.0,
    "walk_then_run": 10.0,
    "run_then_walk": 5.0,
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
    :param n_envs: sub-envs of the training ``DrivingVecEnv`` (None: ``batch_size * group_size``, a GRPO rollout
        scored in one call, :func:`~sb3_rtw.experiments.common.rollout_envs`)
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
    :param protocol: ``"equal"`` (every recipe ``epochs``, the PPO row too) or ``"paper"`` (the budgets of
        :data:`PAPER_EPOCHS`, scaled by ``epochs / 5``: Only Run 3, Run-then-Walk 3 + 2, the other baselines 10;
        the PPO row ``epochs``)
    :param walk_and_run: the Walk-and-Run reading(s), a key of :data:`WALK_AND_RUN_READINGS`: ``"alternate"``
        (Run and Walk stages of ``walk_and_run_period`` epochs in turn, one KL reference and optimizer),
        ``"mixed"`` (one stage of ``0.5 PDMS + 0.5 R_walk / 3``, nearly collinear with PDMS) or ``"both"``
    :param walk_and_run_period: the length of each Run or Walk stage of the alternating reading, in epochs
    :param run_stop: ``"fixed"`` or ``"plateau"``: Run-then-Walk's Run stage also ends once the per-epoch mean EP
        of its rollouts stops improving (the paper's rule, :class:`sb3_rtw.stages.Plateau`), Walk keeps its length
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
    n_envs: int | None = None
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
    protocol: str = "equal"
    walk_and_run: str = "alternate"
    walk_and_run_period: float = 1.0
    run_stop: str = "fixed"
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
        for name, allowed in (("protocol", PROTOCOLS), ("walk_and_run", WALK_AND_RUN_READINGS), ("run_stop", RUN_STOPS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {sorted(allowed)}, got {getattr(self, name)!r}")
        if self.suite not in ("navtest", "navhard", "train"):
            raise ValueError(f"suite must be one of ['navhard', 'navtest', 'train'], got {self.suite!r}")
        seeds = tuple(int(s) for s in self.seeds)
        if not seeds or len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be distinct integers, at least one, got {self.seeds!r}")
        object.__setattr__(self, "seeds", seeds)
        for name in (
            "epochs",
            "walk_and_run_period",
            "delta",
            "eta",
            "learning_rate",
            "clip_range",
            "clip_range_high",
            "max_grad_norm",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.baseline_epochs is not None and not self.baseline_epochs > 0:
            raise ValueError(f"baseline_epochs must be a positive number or None, got {self.baseline_epochs!r}")
        for name in ("curve_scenes", "evals_per_epoch", "rl_scenes", "n_envs", "batch_size", "minibatch_size", "n_epochs"):
            if (name != "n_envs" or self.n_envs is not None) and int(getattr(self, name)) < 1:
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
        if recipe == "walk_and_run":
            period = max(1, round(self.walk_and_run_period * per_epoch)) / per_epoch
            return recipes.walk_and_run_alternating(length, period=period, walk_reward=walk_reward, **walk)
        if recipe == "walk_and_run_mixed":
            return recipes.walk_and_run(length, walk_reward=walk_reward, **walk)
        if recipe == "only_run":
            return recipes.only_run(length)
        if recipe == "only_walk":
            return recipes.only_walk(length, walk_reward=walk_reward, **walk)
        raise ValueError(f"recipe must be one of {ALL_RECIPES}, got {recipe!r}")

    def recipe_names(self) -> tuple[str, ...]:
        """The recipes of this table's rows, in table order (Walk-and-Run's reading(s) from ``walk_and_run``)."""
        readings = WALK_AND_RUN_READINGS[self.walk_and_run]
        return tuple(r for r in ALL_RECIPES if not r.startswith("walk_and_run") or r in readings)

    def recipe_epochs(self, recipe: str) -> float:
        """The budget of ``recipe``'s row in epochs under the config's ``protocol``."""
        if self.protocol == "paper":
            return PAPER_EPOCHS[recipe] * self.epochs / 5.0
        return float(self.epochs)

    def switch(self, recipe: str) -> Any:
        """The stage switch of ``recipe``'s schedule: with ``run_stop="plateau"`` Run-then-Walk's Run stage also ends
        once the per-epoch mean EP of its rollouts has not risen by 0.005 for one epoch, after at least 2 epochs
        (``Plateau("rollout/ep", patience=1, min_delta=0.005, min_epochs=2)``, docs/run_then_walk.md); else
        ``"fixed"``."""
        if self.run_stop == "plateau" and recipe == "run_then_walk":
            from sb3_rtw.stages import Plateau

            return Plateau("rollout/ep", patience=1, min_delta=0.005, min_epochs=2)
        return "fixed"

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
            # the options that pick rows (not what a row trains) stay out, so a row's stored result is reused
            skip = {"seeds", "out", "baseline_epochs", "ppo", "protocol", "walk_and_run"}
            if not self.row.startswith("walk_and_run"):
                skip.add("walk_and_run_period")
            if self.recipe != "run_then_walk":
                skip.add("run_stop")
            data = {k: v for k, v in config.items() if k not in skip}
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
        for recipe in config.recipe_names():
            rest.append(TrialSpec(recipe, seed, config, recipe, config.recipe_epochs(recipe), init, progress_bar))
        if config.baseline_epochs is not None and config.baseline_epochs != config.epochs:
            for recipe in (r for r in BASELINES if r in config.recipe_names()):
                row = f"{recipe}_{_epochs_label(config.baseline_epochs)}ep"
                rest.append(TrialSpec(row, seed, config, recipe, config.baseline_epochs, init, progress_bar))
        if config.ppo:
            rest.append(TrialSpec("ppo", seed, config, None, config.epochs, init, progress_bar))
    return sft, rest


def _epochs_label(epochs: float) -> str:
    return f"{epochs:g}".replace(".", "_")
