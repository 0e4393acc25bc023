"""One trial of the recipe comparison: SFT, a recipe or the PPO row (:func:`run_trial`), and :func:`run_trials`."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_rtw.experiments.common import PLANNERS, clone_human_plans, write_text
from sb3_rtw.experiments.recipe_table.config import (
    METRICS,
    RecipesConfig,
    TrialSpec,
    sft_path,
)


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


#: the endpoint steps at which every rollout's Walk-term activity is recorded (the Delta sensitivity reading)
WALK_TERM_DELTAS = (2.5, 5.0, 10.0)
#: the d_E quantiles recorded per rollout
D_E_QUANTILES = (0.5, 0.9, 0.99, 1.0)


class WalkTermsRecorder(BaseCallback):
    """Per rollout: the stage, the quantiles of the sampled plans' endpoint distance d_E and, at each endpoint step of
    :data:`WALK_TERM_DELTAS`, :func:`sb3_rtw.walk_terms.walk_term_activity` (:attr:`points`; the first rollout holds
    the starting checkpoint's samples).

    :param schedule: the trial's :class:`~sb3_rtw.schedule.StageScheduleCallback` (for the stage name)
    :param eta: the endpoint decrement per step
    """

    def __init__(self, schedule: Any, eta: float):
        super().__init__()
        self.schedule = schedule
        self.eta = eta
        self.points: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        from sb3_rtw.walk_terms import walk_term_activity

        metrics = getattr(self.model, "last_group_metrics", None)
        if not metrics or "endpoint_l1" not in metrics:
            return
        d = np.asarray(metrics["endpoint_l1"], dtype=np.float64)
        d = d[np.isfinite(d)]
        point: dict[str, Any] = {"stage": self.schedule.current_stage.name, "epoch": float(self.model.epoch_progress)}
        for q in D_E_QUANTILES:
            point[f"d_E_q{q:g}"] = float(np.quantile(d, q)) if d.size else float("nan")
        for delta in WALK_TERM_DELTAS:
            for key, value in walk_term_activity(metrics, delta, self.eta).items():
                point[f"{key}@{delta:g}"] = value
        self.points.append(point)


def policy_kl(policy: Any, reference: Any, observations: np.ndarray, samples: int = 4) -> float:
    """The mean over ``observations`` of ``KL(policy || reference)`` summed over a plan's tokens (nats per plan),
    estimated along ``samples`` plans of ``policy`` per observation."""
    import torch as th

    obs = np.repeat(np.asarray(observations), samples, axis=0)
    with th.no_grad():
        tensor = th.as_tensor(obs, dtype=th.float32, device=policy.device)
        raw, _, _ = policy.sample(tensor, deterministic=False)
        return float(policy.kl(tensor, raw, reference).sum(dim=-1).mean())


def run_trial(spec: TrialSpec) -> dict[str, Any]:
    """Run one trial and return its result (see the module docstring); writes ``<spec.out>/result.json``.

    :return: ``row``, ``seed``, ``epochs``, ``metrics`` (the NAVSIM columns on the suite, mean x 100), ``curve``
        (``[{"epoch", **metrics}]`` on the curve subset), ``transitions`` (stage switches, in epochs), ``seconds``,
        ``key`` (:meth:`TrialSpec.key`), for ``sft`` ``checkpoint`` and the SFT ``history``, for a recipe
        ``trained_epochs`` (the epochs it ran: shorter than ``epochs`` where a Plateau ended Run early),
        ``kl_to_sft`` (:func:`policy_kl` on the curve subset) and ``walk_terms`` (:class:`WalkTermsRecorder`)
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

    from sb3_rtw.experiments.common import rollout_envs, train_subset_env

    n_envs = rollout_envs(config.n_envs, config.batch_size, config.group_size)
    return train_subset_env(n_envs, np.asarray(rtw_drive.suite_seeds("train"))[: config.rl_scenes])


def _sft_model(config: RecipesConfig, planner: str, seed: int, venv: Any, progress_bar: bool) -> tuple[Any, dict]:
    """A GRPO model of ``planner`` cloned from the train split's human plans (the comparison's SFT)."""
    import rtw_drive
    import torch as th

    from sb3_rtw.grpo import GRPO

    th.manual_seed(seed)
    kwargs = config.grpo_kwargs(planner)
    model = GRPO(PLANNERS[planner], venv, seed=seed, **kwargs)
    seeds = np.asarray(rtw_drive.suite_seeds("train"))[: config.sft_scenes]
    history = clone_human_plans(
        model,
        seeds,
        progress_bar=progress_bar,
        epochs=config.sft_epochs,
        batch_size=config.sft_batch_size,
        learning_rate=config.sft_learning_rate,
        seed=seed,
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
    switch = config.switch(spec.recipe)
    total = schedule_timesteps(stages, config.rl_scenes, model.group_size, model.batch_size, switch=switch)
    schedule = StageScheduleCallback(stages, switch=switch, save_dir=spec.out, min_safe_support=0.0)
    per_epoch = config.rl_scenes * model.group_size
    evaluator = _curve_evaluator(config)
    curve = CurveCallback(evaluator, per_epoch, config.evals_per_epoch)
    walk_terms = WalkTermsRecorder(schedule, config.eta)
    model.learn(total, callback=[schedule, curve, walk_terms], progress_bar=spec.progress_bar, tb_log_name=spec.row)
    model.save(os.path.join(spec.out, "final.zip"))
    metrics = _final_metrics(model, config, spec.row)
    kl = policy_kl(model.policy, GRPO.load(spec.init, device="cpu").policy, evaluator.observations)
    venv.close()
    transitions = [(name, step / per_epoch) for name, step in schedule.transitions]
    return {
        "metrics": metrics,
        "curve": curve.points,
        "transitions": transitions,
        "trained_epochs": model.num_timesteps / per_epoch,
        "kl_to_sft": kl,
        "walk_terms": walk_terms.points,
    }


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


def _write_json(path: str, data: Any) -> None:
    write_text(path, json.dumps(data, indent=2, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return str(value)
