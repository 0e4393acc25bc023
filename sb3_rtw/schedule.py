"""The Run-then-Walk stage schedule: :class:`StageScheduleCallback` runs a list of :class:`Stage` s on GRPO.

A schedule is a list of stages (:mod:`sb3_rtw.stages`), each with its own reward, length, learning rate, KL
weight and KL reference:

.. code-block:: python

    from sb3_rtw import GRPO, StageScheduleCallback, recipes

    model = GRPO("RunWalkPolicy", env)
    model.learn(10_000_000, callback=StageScheduleCallback(recipes.run_then_walk(), save_dir="runs/ckpt"))

What the callback does:

- **Rewards.** Unless the env already carries a :class:`~sb3_rtw.wrappers.VecStageRewardWrapper` or every
  sub-env a :class:`~sb3_rtw.wrappers.StageRewardWrapper`, it wraps ``model.env`` in a
  ``VecStageRewardWrapper`` holding every stage's reward. An env wrapped by hand keeps the rewards it was given
  for the stage names it knows; the stages' rewards are added for the names it lacks. At each stage start the
  reward of every sub-env is switched (``SubprocVecEnv`` included, through ``env_method("set_stage", name)``).
- **KL reference.** At the start of every stage but the first, a stage with ``reanchor=True`` calls
  ``model.reanchor_reference()``: the reference becomes the policy the previous stage ended with (Walk is
  anchored to the Run checkpoint). The first stage keeps the reference the model starts with, which is the
  starting checkpoint: the SFT policy when training starts from SFT (``reanchor_first=True`` re-anchors it to
  the starting policy explicitly; a warning says when the two differ).
- **Optimisation.** The stage's ``learning_rate`` (with a stage-local ``"constant"`` or ``"cosine"`` schedule,
  replacing ``model.lr_schedule``; GRPO applies it to the optimiser at each update) and ``beta``
  (``model.beta``). A stage that leaves them ``None`` uses the model's own.
- **Length and switching.** A stage lasts ``epochs`` passes over the env's query seeds (``model.epoch_progress``)
  or ``timesteps`` env steps (``model.num_timesteps``), whichever comes first. With ``switch=Plateau(...)``
  every stage but the last also ends when its per-epoch mean of a rollout metric stops improving (the paper
  stops Run "once EP has essentially plateaued"). Switches happen between updates, at the start of a rollout,
  so a rollout and its update always belong to one stage. When the last stage ends, training stops.
- **Checkpoints.** At each stage end the model is saved atomically to ``<save_dir>/<stage name>_end.zip``.
- **Logging.** ``schedule/stage`` (index), ``schedule/safe_support`` (share of groups with at least one sample
  passing the Walk gate; Walk learns nothing from a group where no sample passes it, so a warning is issued
  when it is low at the switch into a Walk stage) and each switch as TensorBoard text ``schedule/transition``.
  Per rollout ``rollout/walk_endpoint_active``, ``rollout/walk_endpoint_varies`` and ``rollout/walk_gate_varies``
  (:mod:`sb3_rtw.walk_terms`); a warning once per stage whose endpoint term was constant in every group throughout.
- **Resuming.** The schedule's state lives in ``model.schedule_state``, which GRPO saves in its zip. A callback
  on a model loaded from a mid-Walk checkpoint resumes in Walk without re-anchoring (the zip's reference
  policy is the Run anchor); one loaded from ``run_end.zip`` switches to Walk and anchors it to that policy.

:class:`Stage`, :class:`Plateau`, :class:`StageLRSchedule`, :func:`schedule_timesteps` and
``STAGE_LR_SCHEDULES`` live in :mod:`sb3_rtw.stages` and are re-exported here: models saved before the move
pickle their stage learning-rate schedule as ``sb3_rtw.schedule.StageLRSchedule``.
"""

from __future__ import annotations

import math
import os
import pickle
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_rtw.rewards import DEFAULT_GATE_TERMS
from sb3_rtw.stages import (
    EPOCH_TOLERANCE,
    STAGE_LR_SCHEDULES,
    STAGE_MODEL_OPTIONS,
    Plateau,
    Stage,
    StageLRSchedule,
    schedule_timesteps,
    stage_updates,
)
from sb3_rtw.walk_terms import WalkTermMonitor
from sb3_rtw.wrappers import StageRewardWrapper, VecStageRewardWrapper, find_vec_stage_wrapper

_EPS = EPOCH_TOLERANCE


def _grpo_class() -> type:
    """sb3_rtw.grpo.GRPO, imported lazily (the schedule module must import without it)."""
    from sb3_rtw.grpo import GRPO

    return GRPO


def env_query_seeds(env: Any) -> Any:
    """The env's finite list of query seeds, or None (GRPO's epochs iterate it)."""
    from sb3_rtw.replay import env_query_seeds as query_seeds

    return query_seeds(env)


class StageScheduleCallback(BaseCallback):
    """Run a schedule of :class:`Stage` s on a GRPO model (see the module docstring).

    :param stages: the stages, in order (e.g. :func:`sb3_rtw.recipes.run_then_walk`)
    :param switch: ``"fixed"`` (each stage runs its own length) or a :class:`Plateau`
    :param save_dir: where to save ``<stage name>_end.zip`` at each stage end (None: no checkpoints)
    :param min_safe_support: warn at the switch into a Walk stage when ``schedule/safe_support`` is below this
    :param reanchor_first: also re-anchor the reference to the starting policy at the first stage's start
    :param missing_metrics: for the wrapper the callback adds: what a step without metrics gets
        (``"zero"``, ``"env"`` or ``"raise"``, see :mod:`sb3_rtw.wrappers`)
    :param verbose: 0 silent, 1 prints each switch and checkpoint
    """

    def __init__(
        self,
        stages: Sequence[Stage],
        switch: str | Plateau = "fixed",
        save_dir: str | os.PathLike | None = None,
        min_safe_support: float = 0.5,
        reanchor_first: bool = False,
        missing_metrics: str = "zero",
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose=verbose)
        if isinstance(stages, Stage) or not isinstance(stages, Sequence) or not stages:
            raise ValueError(f"stages must be a non-empty list of Stage (e.g. recipes.run_then_walk()), got {stages!r}")
        for stage in stages:
            if not isinstance(stage, Stage):
                raise ValueError(f"stages must all be Stage instances, got {stage!r}")
        names = [stage.name for stage in stages]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            raise ValueError(f"stage names must be unique, got duplicates {duplicates} in {names}")
        if not (isinstance(switch, Plateau) or switch == "fixed"):
            raise ValueError(f"switch must be 'fixed' or a Plateau(...), got {switch!r}")
        if not (isinstance(min_safe_support, (int, float)) and 0 <= min_safe_support <= 1):
            raise ValueError(f"min_safe_support must be in [0, 1], got {min_safe_support!r}")
        self.stages = list(stages)
        self.switch = switch
        self.save_dir = None if save_dir is None else Path(save_dir)
        self.min_safe_support = float(min_safe_support)
        self.reanchor_first = bool(reanchor_first)
        self.missing_metrics = missing_metrics
        #: the share of groups with a sample that passes the Walk gate, from the latest rollout (None before one)
        self.safe_support: float | None = None
        #: checkpoint paths saved at stage ends, by stage name
        self.checkpoints: dict[str, Path] = {}
        self.state: dict[str, Any] = {}
        self._vec_wrapper: VecStageRewardWrapper | None = None
        self._sub_env_wrapped = False
        self._seen_metrics: Any = None
        self._rollout_bucket = 0
        self._support_check_pending = False
        self._lr_schedule: StageLRSchedule | None = None
        self._base_lr_schedule: Any = None
        #: the index of the stage whose switch was already logged at the end of the previous stage's last rollout
        self._transition_logged: int | None = None
        #: Walk's endpoint and gate activity per rollout (``rollout/walk_*``), a warning when R_end is dead
        self.walk_terms = WalkTermMonitor(self.stages)

    # ------------------------------------------------------------------------------------------- public state

    @property
    def stage_index(self) -> int:
        """The index of the current stage."""
        return int(self.state.get("index", 0))

    @property
    def current_stage(self) -> Stage:
        """The current :class:`Stage` (``.name`` is its name)."""
        return self.stages[self.stage_index]

    @property
    def transitions(self) -> list[tuple[str, int]]:
        """``(stage name, model.num_timesteps)`` at the start of each stage, the first one included."""
        return [(str(name), int(step)) for name, step in self.state.get("transitions", [])]

    @property
    def finished(self) -> bool:
        """Whether the last stage has ended."""
        return bool(self.state.get("done", False))

    # ------------------------------------------------------------------------------------------------ set-up

    def _init_callback(self) -> None:
        model = self.model
        grpo = _grpo_class()
        if not isinstance(model, grpo):
            raise TypeError(
                f"StageScheduleCallback drives a sb3_rtw.GRPO model (it re-anchors GRPO's KL reference policy, sets "
                f"its beta and reads its per-group rollout metrics), got a {type(model).__name__}"
            )
        no_epochs = self._epoch_progress() is None or env_query_seeds(model.env) is None
        in_epochs = [stage.name for stage in self.stages if stage.epochs is not None]
        if no_epochs and in_epochs:
            raise ValueError(
                f"the stages {in_epochs} are measured in epochs (passes over the env's query_seeds) but the env exposes "
                "no query_seeds; give those stages timesteps= (and epochs=None) instead"
            )
        if no_epochs and isinstance(self.switch, Plateau):
            raise ValueError(
                "switch=Plateau(...) counts its patience, min_epochs and max_epochs in epochs (passes over the env's "
                "query_seeds), and this env exposes no query_seeds; use switch='fixed' with stages of timesteps=, or "
                "give the env a finite list of query_seeds"
            )
        self._setup_env()
        saved = getattr(model, "schedule_state", None)
        names = [stage.name for stage in self.stages]
        base = model.lr_schedule
        while isinstance(base, StageLRSchedule) and base.base is not None:
            base = base.base
        self._base_lr_schedule = base
        # a rollout from before this callback (a previous learn() call, a loaded model) is not this stage's
        self._seen_metrics = getattr(model, "last_group_metrics", None)
        if saved and list(saved.get("stage_names", [])) == names and not saved.get("done", False):
            self.state = saved
            model.schedule_state = saved
            self._sync_counters()
            self._start_stage(self.stage_index, resumed=True)
        else:
            if saved:
                warnings.warn(
                    f"model.schedule_state holds {'a finished' if saved.get('done') else 'another'} schedule "
                    f"({saved.get('stage_names')}); starting the schedule {names} from its first stage"
                )
            self.state = {
                "stage_names": names,
                "index": 0,
                "elapsed_timesteps": 0,
                "elapsed_epochs": 0.0,
                "transitions": [],
                "saved": [],
                "done": False,
                "base_beta": getattr(model, "beta", None),
                "plateau": self._fresh_plateau(),
            }
            model.schedule_state = self.state
            self._sync_counters()
            self._warn_if_reference_differs()
            self._start_stage(0)

    def _setup_env(self) -> None:
        env: VecEnv = self.model.env
        if env is None:
            raise ValueError("StageScheduleCallback needs the model to have an env (model.env is None)")
        wrapper = find_vec_stage_wrapper(env)
        if wrapper is not None:
            self._vec_wrapper = wrapper
            for stage in self.stages:
                if stage.name not in wrapper.stage_names:
                    wrapper.add_reward(stage.name, stage.reward_fn)
            return
        try:
            wrapped = [bool(w) for w in env.env_is_wrapped(StageRewardWrapper)]
        except (AttributeError, NotImplementedError):
            wrapped = [False] * env.num_envs
        if wrapped and all(wrapped):
            self._sub_env_wrapped = True
            for i, known in enumerate(env.get_attr("stage_names")):
                for stage in self.stages:
                    if stage.name in known:
                        continue
                    try:
                        env.env_method("add_reward", stage.name, stage.reward_fn, indices=[i])
                    except (AttributeError, TypeError, pickle.PicklingError) as error:
                        raise ValueError(
                            f"could not send the reward of stage {stage.name!r} to sub-env {i} ({error}); give each "
                            "sub-env's StageRewardWrapper that reward by hand, or use a module-level function"
                        ) from error
            return
        if any(wrapped):
            raise ValueError(
                f"only some sub-envs carry a StageRewardWrapper ({wrapped}); wrap all of them, or none "
                "(the callback then adds a VecStageRewardWrapper)"
            )
        self._vec_wrapper = VecStageRewardWrapper(
            env,
            {stage.name: stage.reward_fn for stage in self.stages},
            stage=self.stages[0].name,
            missing_metrics=self.missing_metrics,
        )
        self.model.env = self._vec_wrapper

    def _set_env_stage(self, name: str) -> None:
        if self._vec_wrapper is not None:
            self._vec_wrapper.set_stage(name)
        else:
            self.model.env.env_method("set_stage", name)

    def _warn_if_reference_differs(self) -> None:
        first = self.stages[0]
        ref = getattr(self.model, "ref_policy", None)
        if self.reanchor_first or ref is None or not (first.beta if first.beta is not None else self.state["base_beta"]):
            return
        try:
            policy_state, ref_state = self.model.policy.state_dict(), ref.state_dict()
            differs = any(not np.array_equal(policy_state[k].cpu().numpy(), ref_state[k].cpu().numpy()) for k in ref_state)
        except (AttributeError, KeyError, RuntimeError):
            return
        if differs:
            warnings.warn(
                f"the first stage {first.name!r} keeps the model's KL reference, which differs from the starting "
                "policy: call model.reanchor_reference() after SFT, or pass reanchor_first=True, if the reference "
                "should be the starting checkpoint"
            )

    # ---------------------------------------------------------------------------------------------- counters

    def _epoch_progress(self) -> float | None:
        for name in ("epoch_progress", "current_epoch"):
            value = getattr(self.model, name, None)
            if value is not None:
                return float(value)
        return None

    def _sync_counters(self) -> None:
        self._last_timesteps = int(self.model.num_timesteps)
        self._last_epochs = self._epoch_progress()

    def _account(self) -> None:
        """Add the timesteps / epochs done since the last call to the current stage."""
        timesteps = int(self.model.num_timesteps)
        delta = timesteps - self._last_timesteps
        self.state["elapsed_timesteps"] += timesteps if delta < 0 else delta
        self._last_timesteps = timesteps
        epochs = self._epoch_progress()
        if epochs is not None:
            last = self._last_epochs if self._last_epochs is not None else epochs
            delta_epochs = epochs - last
            self.state["elapsed_epochs"] += epochs if delta_epochs < 0 else delta_epochs
            self._last_epochs = epochs

    def _epoch_index(self) -> int:
        """The index of the stage epoch in progress (0 for the stage's first)."""
        return math.floor(self.state["elapsed_epochs"] + _EPS)

    def _stage_length_epochs(self, stage: Stage) -> float | None:
        if isinstance(self.switch, Plateau) and not self._is_last(stage) and self.switch.max_epochs is not None:
            return float(self.switch.max_epochs) if stage.epochs is None else min(float(self.switch.max_epochs), stage.epochs)
        return stage.epochs

    def _stage_progress(self) -> float:
        stage = self.current_stage
        fractions = []
        if stage.timesteps is not None:
            fractions.append(self.state["elapsed_timesteps"] / stage.timesteps)
        epochs = self._stage_length_epochs(stage)
        if epochs is not None:
            fractions.append(self.state["elapsed_epochs"] / epochs)
        return min(max(fractions, default=0.0), 1.0)

    def _is_last(self, stage: Stage) -> bool:
        return stage is self.stages[-1]

    # ------------------------------------------------------------------------------------------ group metrics

    def _fresh_plateau(self) -> dict[str, Any]:
        return {"bucket": 0, "sum": 0.0, "count": 0, "epoch_means": [], "best": None, "since_best": 0}

    def _support_gate(self) -> tuple[str, ...]:
        for stage in self.stages[self.stage_index :]:
            if stage.gate_terms is not None:
                return stage.gate_terms
        return DEFAULT_GATE_TERMS

    def _process_group_metrics(self) -> None:
        """Read the latest rollout's per-group metrics once: safe support, plateau bucket."""
        metrics = getattr(self.model, "last_group_metrics", None)
        if metrics is None or metrics is self._seen_metrics:
            return
        self._seen_metrics = metrics
        gate = self._support_gate()
        if all(key in metrics for key in gate):
            passed = np.ones(np.atleast_2d(np.asarray(metrics[gate[0]])).shape, dtype=bool)
            for key in gate:
                passed &= np.atleast_2d(np.asarray(metrics[key], dtype=np.float64)) > 0
            self.safe_support = float(passed.any(axis=1).mean())
            self.logger.record("schedule/safe_support", self.safe_support)
        if self._support_check_pending and self.safe_support is not None:
            self._support_check_pending = False
            self._check_safe_support()
        if isinstance(self.switch, Plateau) and not self._is_last(self.current_stage):
            value = self._plateau_value(metrics)
            plateau = self.state["plateau"]
            if self._rollout_bucket != plateau["bucket"]:
                self._close_epochs(self._rollout_bucket)
            plateau["sum"] += value
            plateau["count"] += 1

    def _plateau_value(self, metrics: dict[str, Any]) -> float:
        key = self.switch.key
        if key in ("reward", "ep_rew_mean"):
            rewards = getattr(self.model, "last_group_rewards", None)
            if rewards is None:
                raise ValueError(f"Plateau metric {self.switch.metric!r} needs model.last_group_rewards, which is None")
            return float(np.mean(rewards))
        if key not in metrics:
            raise KeyError(
                f"Plateau metric {self.switch.metric!r}: the rollout metrics have no key {key!r}; "
                f"known: {', '.join(sorted(metrics))} (and 'reward')"
            )
        return float(np.mean(metrics[key]))

    def _close_epochs(self, upto: int) -> None:
        """Close every epoch bucket before ``upto``: its mean updates the best value and the patience count."""
        plateau = self.state["plateau"]
        while plateau["bucket"] < upto:
            if plateau["count"]:
                mean = plateau["sum"] / plateau["count"]
                plateau["epoch_means"].append(mean)
                self.logger.record("schedule/plateau_metric", mean)
                best = plateau["best"]
                sign = 1.0 if self.switch.mode == "max" else -1.0
                if best is None or sign * (mean - best) > self.switch.min_delta:
                    plateau["best"], plateau["since_best"] = mean, 0
                else:
                    plateau["since_best"] += 1
            plateau["bucket"] += 1
            plateau["sum"], plateau["count"] = 0.0, 0

    def _check_safe_support(self) -> None:
        if self.safe_support is not None and self.safe_support < self.min_safe_support:
            warnings.warn(
                f"schedule/safe_support is {self.safe_support:.2f} at the switch into the Walk stage "
                f"{self.current_stage.name!r} (threshold {self.min_safe_support:.2f}): Walk learns nothing from a "
                f"group in which no sample passes its gate {self._support_gate()}; consider a longer Run stage, "
                "a larger group_size or a looser gate"
            )

    # --------------------------------------------------------------------------------------------- switching

    def _stage_complete(self) -> bool:
        stage = self.current_stage
        if stage.timesteps is not None and self.state["elapsed_timesteps"] >= stage.timesteps:
            return True
        epochs = self._stage_length_epochs(stage)
        if epochs is not None and self.state["elapsed_epochs"] >= epochs - _EPS:
            return True
        if isinstance(self.switch, Plateau) and not self._is_last(stage):
            plateau = self.state["plateau"]
            if self._epoch_index() > plateau["bucket"]:
                self._close_epochs(self._epoch_index())
            n_epochs = len(plateau["epoch_means"])
            if n_epochs >= self.switch.min_epochs and plateau["since_best"] >= self.switch.patience:
                return True
        return False

    def _start_stage(self, index: int, resumed: bool = False) -> None:
        stage = self.stages[index]
        model = self.model
        previous = self.stages[index - 1].name if index > 0 else None
        self.state["index"] = index
        reanchored = False
        if not resumed:
            self.state["elapsed_timesteps"] = 0
            self.state["elapsed_epochs"] = 0.0
            self.state["plateau"] = self._fresh_plateau()
            if stage.reanchor and (index > 0 or self.reanchor_first):
                model.reanchor_reference()
                reanchored = True
            self.state["transitions"].append([stage.name, int(model.num_timesteps)])
        self._set_env_stage(stage.name)
        base_beta = self.state.get("base_beta")
        if hasattr(model, "beta") and (stage.beta is not None or base_beta is not None):
            model.beta = float(stage.beta if stage.beta is not None else base_beta)
        if stage.learning_rate is not None or stage.lr_schedule != "constant":
            base = self._base_lr_schedule
            lr = stage.learning_rate
            if lr is None:
                lr = float(base(getattr(model, "_current_progress_remaining", 1.0)))
            self._lr_schedule = StageLRSchedule(lr, stage.lr_schedule, base=base)
            self._lr_schedule.progress = self._stage_progress()
            model.lr_schedule = self._lr_schedule
        else:
            self._lr_schedule = None
            model.lr_schedule = self._base_lr_schedule
        optimizer_reset = not resumed and stage.resets_optimizer and hasattr(model, "reset_optimizer")
        if optimizer_reset:
            model.reset_optimizer(stage.optimizer_class, stage.optimizer_kwargs)
        self._apply_model_options(stage)
        self._rollout_bucket = self._epoch_index()
        if resumed:
            text = f"resumed in stage {stage.name!r} ({index}) at timestep {model.num_timesteps}"
        elif previous is None:
            text = f"stage {stage.name!r} (0) starts at timestep {model.num_timesteps}"
        else:
            text = self._transition_text(index, reanchored, optimizer_reset)
        if self._transition_logged != index or resumed:  # a switch is logged with the previous stage's last rollout
            self.logger.record("schedule/transition", text, exclude=("stdout", "log", "json", "csv"))
            self.logger.record("schedule/stage", index)
        self._transition_logged = None
        if self.verbose >= 1:
            print(f"[StageSchedule] {text}")
        if stage.is_walk and not resumed:
            if index > 0 and self.safe_support is not None:
                self._check_safe_support()
            else:
                self._support_check_pending = True

    def _transition_text(self, index: int, reanchored: bool, optimizer_reset: bool) -> str:
        return (
            f"stage {self.stages[index - 1].name!r} -> {self.stages[index].name!r} ({index}) at timestep "
            f"{self.model.num_timesteps}"
            f"{'; KL reference re-anchored to the current policy' if reanchored else ''}"
            f"{'; fresh optimizer' if optimizer_reset else ''}"
        )

    def _apply_model_options(self, stage: Stage) -> None:
        """Set the GRPO options the stage sets (dynamic sampling, GSPO, several rewards, reference sync); put the
        model's own back for those it leaves None."""
        model = self.model
        base = self.state.setdefault(
            "base_options", {name: getattr(model, name) for name in STAGE_MODEL_OPTIONS if hasattr(model, name)}
        )
        options = stage.model_options()
        for name in STAGE_MODEL_OPTIONS:
            if hasattr(model, name) and (name in options or name in base):
                setattr(model, name, options[name] if name in options else base[name])

    def _log_coming_transition(self) -> None:
        """At the end of a stage's last rollout: log the switch the next rollout start makes, so that TensorBoard
        shows ``schedule/transition`` at the switch's timestep (the dump after this rollout), not one rollout later."""
        if self.state["done"] or self.stage_index + 1 >= len(self.stages) or not self._stage_complete():
            return
        index = self.stage_index + 1
        stage = self.stages[index]
        text = self._transition_text(index, stage.reanchor, stage.resets_optimizer and hasattr(self.model, "reset_optimizer"))
        self.logger.record("schedule/transition", text, exclude=("stdout", "log", "json", "csv"))
        self._transition_logged = index

    def _end_stage(self) -> None:
        stage = self.current_stage
        if stage.name not in self.state["saved"]:
            self.state["saved"].append(stage.name)
            if self.save_dir is not None:
                self._save(stage.name)

    def _save(self, name: str) -> None:
        self.save_dir.mkdir(parents=True, exist_ok=True)
        path = self.save_dir / f"{name}_end.zip"
        handle, tmp = tempfile.mkstemp(prefix=f".{name}_end.", suffix=".zip", dir=self.save_dir)
        os.close(handle)
        try:
            self.model.save(tmp)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.remove(tmp)
            raise
        self.checkpoints[name] = path
        if self.verbose >= 1:
            print(f"[StageSchedule] saved {path}")

    def _advance(self) -> None:
        """End the current stage if it is complete and start the next one (or finish the schedule)."""
        while not self.state["done"] and self._stage_complete():
            last = self.stage_index + 1 == len(self.stages)
            # the last stage's checkpoint records a finished schedule (a later callback starts it over)
            self.state["done"] = last
            self._end_stage()
            if not last:
                self._start_stage(self.stage_index + 1)
            elif self.verbose >= 1:
                print(f"[StageSchedule] schedule finished at timestep {self.model.num_timesteps}")

    # ----------------------------------------------------------------------------------------------- hooks

    def _on_rollout_start(self) -> None:
        # Counters are read at rollout ends only: GRPO draws the next batch's seeds (advancing epoch_progress)
        # before this hook, so the progress read here would already count the rollout about to be collected.
        self._process_group_metrics()
        self._advance()
        self._rollout_bucket = self._epoch_index()
        if self._lr_schedule is not None:  # the update after this rollout uses the stage progress before it
            self._lr_schedule.progress = self._stage_progress()

    def _on_training_start(self) -> None:
        total = self.locals.get("total_timesteps")
        self._learn_total = None if total is None else int(total)
        needed = self._remaining_timesteps()
        if self._learn_total is not None and needed is not None:
            budget = self._learn_total - int(self.model.num_timesteps)
            if budget < needed:
                warnings.warn(
                    f"learn() has {budget} timesteps left but the schedule needs {needed} more to finish its last stage "
                    f"{self.stages[-1].name!r}: training will stop in the middle of a stage and "
                    f"{self.stages[-1].name}_end.zip will not be written; pass sb3_rtw.stages.schedule_timesteps(...) "
                    "as total_timesteps"
                )

    def _remaining_timesteps(self) -> int | None:
        """The timesteps the schedule still needs from here, in whole updates (None if it cannot say)."""
        model = self.model
        seeds = env_query_seeds(model.env)
        try:
            episode_length = max(1, round(float(getattr(model, "_episode_length_estimate", 1.0))))
            batch_size, rollout = int(model.batch_size), int(model.batch_size) * int(model.group_size) * episode_length
        except (AttributeError, TypeError, ValueError):
            return None
        total = 0
        for i, stage in enumerate(self.stages[self.stage_index :]):
            epochs, timesteps = self._stage_length_epochs(stage), stage.timesteps
            if epochs is not None and seeds is None:
                return None
            if i == 0:  # the current stage: what is left of it
                epochs = None if epochs is None else epochs - self.state["elapsed_epochs"]
                timesteps = None if timesteps is None else timesteps - self.state["elapsed_timesteps"]
            n_seeds = 1 if seeds is None else len(seeds)
            total += stage_updates(epochs, timesteps, n_seeds, batch_size, rollout) * rollout
        return total

    def _on_step(self) -> bool:
        return not self.state["done"]

    def _on_rollout_end(self) -> None:
        self._process_group_metrics()  # into the bucket of the epoch this rollout started in
        self.walk_terms.on_rollout_end(self.stage_index, getattr(self.model, "last_group_metrics", None), self.logger)
        self._account()
        self.logger.record("schedule/stage", self.stage_index)
        self.logger.record("schedule/stage_progress", self._stage_progress())
        self._log_coming_transition()

    def _on_training_end(self) -> None:
        self._process_group_metrics()
        self._account()
        self.walk_terms.finish()
        if not self.state["done"] and self._stage_complete():
            self.state["done"] = self.stage_index + 1 == len(self.stages)
            self._end_stage()
        total = getattr(self, "_learn_total", None)
        if not self.state["done"] and total is not None and int(self.model.num_timesteps) >= total:
            warnings.warn(
                f"learn()'s total_timesteps ({total}) ran out in stage {self.current_stage.name!r} at "
                f"{100 * self._stage_progress():.0f} % of it: the schedule did not finish, {self.stages[-1].name}_end.zip "
                "was not written (a later learn(..., reset_num_timesteps=False) with this callback's stages resumes it)"
            )


__all__ = ["STAGE_LR_SCHEDULES", "Plateau", "Stage", "StageLRSchedule", "StageScheduleCallback", "schedule_timesteps"]
