"""``sb3-rtw train``: a recipe's stages with GRPO on rtw_drive, configured by a YAML file (``configs/``).

The config is checked against :data:`sb3_rtw.experiments.config.TRAIN_SCHEMA` before anything runs. The budget is
:func:`sb3_rtw.stages.schedule_timesteps` (whole updates), so every stage runs its full length and every stage's
checkpoint is written. Ctrl-C saves ``<out>/checkpoint.zip`` and ``sb3-rtw train --resume <out>`` continues the same
stage schedule from the furthest checkpoint of the folder (:mod:`sb3_rtw.experiments.checkpoints`).
"""

from __future__ import annotations

import contextlib
import inspect
import os
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import rtw_drive
import torch as th

from sb3_rtw import recipes
from sb3_rtw.experiments.checkpoints import (
    CHECKPOINT,
    Interrupted,
    PeriodicCheckpoint,
    StopOnInterrupt,
    graceful_interrupt,
    latest_checkpoint,
    no_traceback_on_interrupt,
    read_model_zip,
    stage_summary,
)
from sb3_rtw.experiments.common import (
    PLANNERS,
    clone_human_plans,
    default_policy_kwargs,
    rollout_envs,
    train_subset_env,
    write_text,
)
from sb3_rtw.experiments.config import TRAIN_SCHEMA, ConfigError, load_train_config, validate_train_config
from sb3_rtw.experiments.evaluation import suite_table
from sb3_rtw.experiments.plotting import markdown_table
from sb3_rtw.grpo import GRPO
from sb3_rtw.schedule import StageScheduleCallback
from sb3_rtw.stages import schedule_timesteps

#: the top-level keys of a ``sb3-rtw train`` config (the schema, :data:`~sb3_rtw.experiments.config.TRAIN_SCHEMA`)
CONFIG_KEYS = tuple(TRAIN_SCHEMA.fields)
#: the validated config of a run, written into its folder (what ``--resume`` reads)
RUN_CONFIG = "config.yaml"


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run with ``threads`` torch intra-op threads (None: leave torch's setting), restoring it afterwards."""
    previous = th.get_num_threads()
    if threads is not None:
        th.set_num_threads(int(threads))
    try:
        yield
    finally:
        th.set_num_threads(previous)


def _write_config(path: str, config: Mapping[str, Any]) -> None:
    import yaml

    header = "# the validated config of this run (sb3-rtw train --resume reads it)\n"
    write_text(path, header + yaml.safe_dump(dict(config), sort_keys=False))


def train_recipe(
    config: Mapping[str, Any],
    recipe: str | None = None,
    progress_bar: bool = True,
    verbose: int = 1,
    resume: bool = False,
    source: str | None = None,
) -> dict[str, Any]:
    """``sb3-rtw train``: optional SFT, then a recipe's stages with GRPO on rtw_drive, then a navtest table.

    :param config: the parsed YAML config (see ``configs/*.yaml`` and :data:`~sb3_rtw.experiments.config.TRAIN_SCHEMA`):
        ``planner``, ``seed``, ``out``, ``threads``, ``device``, ``checkpoint_every``, ``env`` (``n_envs``,
        ``scenes``: train seeds per epoch), ``sft`` (``scenes``, ``epochs``, ``batch_size``, ``learning_rate``; omit
        to skip SFT), ``init`` (instead of ``sft``: a GRPO zip of the same planner whose policy weights start a fresh
        schedule at timestep 0, with a fresh optimizer, and are the first stage's KL reference; its network is the
        zip's, ``policy_kwargs`` may override e.g. the optimizer; ``--resume`` is what continues a run), ``recipe``
        (``name`` and the recipe function's
        keyword arguments), ``grpo`` (GRPO keyword arguments), ``policy_kwargs``, ``eval`` (``suite``,
        ``n_scenes``; omit to skip)
    :param recipe: recipe name, overriding ``config["recipe"]["name"]``
    :param progress_bar: show progress bars (demonstrations, SFT, GRPO timesteps, evaluation)
    :param verbose: print the phases, the stage switches and the table
    :param resume: continue the run in ``config["out"]`` from its furthest checkpoint (same stage schedule)
    :param source: the config's file, named in errors
    :return: ``paths`` (checkpoints, table), ``transitions``, ``num_timesteps`` and ``table`` (when evaluated)
    :raises ConfigError: for a config the schema refuses (before anything runs)
    :raises Interrupted: after Ctrl-C, once the current model is saved
    """
    config = validate_train_config(config, recipe=recipe, source=source)
    with torch_threads(config.get("threads")):
        return _train(config, progress_bar=progress_bar, verbose=verbose, resume=resume)


def load_scene_source(path: str | None) -> list[Any] | None:
    """The scenes of ``--scenes`` / the config key ``scenes``: NAVSIM metric caches (a cache root, a metadata CSV,
    a pickle; :func:`rtw_drive.load_metric_caches`), or None when not given."""
    if not path:
        return None
    from rtw_drive.scenes.navsim import MetricCacheError

    try:
        return rtw_drive.load_metric_caches(path)
    except MetricCacheError as error:
        raise ConfigError("scenes", str(error)) from None


def clone_scene_plans(model: GRPO, scenes: list[Any], progress_bar: bool = True, **kwargs: Any) -> dict[str, Any]:
    """SFT on given scenes (e.g. NAVSIM's): :func:`~sb3_rtw.experiments.common.clone_human_plans`'s behaviour
    cloning of their human plans, with the same held-out share."""
    from sb3_rtw.experiments.common import HELD_OUT_EVERY
    from sb3_rtw.sft import behaviour_cloning, collect_demonstrations

    env = rtw_drive.DrivingEnv(scenes=scenes)
    obs, actions = collect_demonstrations(env, env.query_seeds, progress_bar=progress_bar)
    n_val = max(1, len(scenes) // HELD_OUT_EVERY)
    return behaviour_cloning(
        model, obs[n_val:], actions[n_val:], progress_bar=progress_bar, validation=(obs[:n_val], actions[:n_val]),
        l2_dims=2, **kwargs,
    )  # fmt: skip


def resume_config(folder: str) -> dict[str, Any]:
    """The validated config of the run in ``folder`` (its ``config.yaml``), with ``out`` set to ``folder``."""
    path = os.path.join(folder, RUN_CONFIG)
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"--resume: no such folder {folder!r}")
    if not os.path.exists(path):
        raise FileNotFoundError(f"--resume: {folder!r} holds no {RUN_CONFIG} (was it written by sb3-rtw train?)")
    config = load_train_config(path)
    config["out"] = folder
    return config


def _rollout_shape(grpo_kwargs: Mapping[str, Any]) -> tuple[int, int]:
    """``(batch_size, group_size)`` of the GRPO model the config builds (GRPO's defaults where it leaves them out)."""
    params = inspect.signature(GRPO.__init__).parameters
    return tuple(int(grpo_kwargs.get(name, params[name].default)) for name in ("batch_size", "group_size"))  # type: ignore[return-value]


def _build_model(config: Mapping[str, Any], venv: Any, out: str) -> GRPO:
    planner, seed = config["planner"], int(config["seed"])
    grpo_kwargs = dict(config.get("grpo") or {})
    init = config.get("init")
    # with init, the network is the init model's (its policy_kwargs, which the config's may override, e.g. the optimizer)
    base_kwargs = dict(read_model_zip(init, "init").get("policy_kwargs") or {}) if init else default_policy_kwargs(planner)
    try:
        model = GRPO(
            PLANNERS[planner], venv, policy_kwargs={**base_kwargs, **dict(config.get("policy_kwargs") or {})},
            tensorboard_log=os.path.join(out, "tb"), seed=seed, device=config["device"], **grpo_kwargs,
        )  # fmt: skip
    except (ValueError, TypeError) as error:  # GRPO's and the policy's own checks of the config's values
        key = "policy_kwargs" if "policy" in str(error).lower() and "grpo" not in str(error).lower() else "grpo"
        raise ConfigError(key, str(error).splitlines()[0]) from None
    if init:
        _start_from(model, init)
    return model


def _start_from(model: GRPO, init: str) -> None:
    """``init``: the policy weights of the zip ``init`` in a fresh model (timestep 0, a fresh optimizer, no schedule
    state), those weights being the KL reference of the first stage. Only ``--resume`` continues a schedule."""
    from stable_baselines3.common.save_util import load_from_zip_file

    _, params, _ = load_from_zip_file(init, device=model.device, load_data=False)
    try:
        model.policy.load_state_dict(params["policy"])
    except (KeyError, RuntimeError) as error:
        first = str(error).splitlines()[0] if str(error) else "no policy weights"
        raise ConfigError("init", f"{init!r}: its policy weights do not fit this config's policy_kwargs ({first})") from None
    if model.ref_policy is not None:
        model.reanchor_reference()


def _train(config: dict[str, Any], progress_bar: bool, verbose: int, resume: bool) -> dict[str, Any]:
    name = config["recipe"]["name"]
    stages = recipes.get_recipe(name, **{k: v for k, v in config["recipe"].items() if k != "name"})
    out = str(config.get("out") or os.path.join("runs", name))
    config["out"] = out
    os.makedirs(out, exist_ok=True)
    seed = int(config["seed"])
    th.manual_seed(seed)

    env_cfg = dict(config.get("env") or {})
    navsim_scenes = load_scene_source(config.get("scenes"))
    n_envs = rollout_envs(env_cfg.get("n_envs"), *_rollout_shape(dict(config.get("grpo") or {})))
    if navsim_scenes is None:
        train_seeds = np.asarray(rtw_drive.suite_seeds("train"))
        rl_seeds = train_seeds[: int(env_cfg.get("scenes") or len(train_seeds))]
        venv = train_subset_env(n_envs, rl_seeds)
    else:  # NAVSIM metric caches (docs/navsim.md): seeds are the scenes' positions in the loaded list
        train_seeds = np.arange(len(navsim_scenes))
        rl_seeds = train_seeds[: int(env_cfg.get("scenes") or len(train_seeds))]
        venv = rtw_drive.DrivingVecEnv(num_envs=n_envs, scenes=[navsim_scenes[i] for i in rl_seeds])
    paths: dict[str, str] = {}
    stage_zips = [f"{stage.name}_end.zip" for stage in stages]
    start = latest_checkpoint(out, ["sft.zip", *stage_zips, CHECKPOINT]) if resume else None
    if start is not None:
        model = GRPO.load(start, env=venv, device=config["device"], tensorboard_log=os.path.join(out, "tb"))
        if verbose:
            print(f"resuming {out} from {start} at timestep {model.num_timesteps}", flush=True)
    else:
        model = _build_model(config, venv, out)
        _write_config(os.path.join(out, RUN_CONFIG), config)
        if verbose and not config.get("init") and not config.get("sft"):
            print("no sft section and no init: GRPO starts from a randomly initialised policy", flush=True)
        if config.get("init") and verbose:
            print(f"init: the policy weights of {config['init']} (the KL reference), a fresh schedule", flush=True)
        if config.get("sft"):
            sft = dict(config["sft"])
            demo_seeds = train_seeds[: int(sft.pop("scenes", len(train_seeds)))]
            with no_traceback_on_interrupt(f"SFT (nothing saved; sb3-rtw train --resume {out} runs it again)"):
                if navsim_scenes is None:
                    clone_human_plans(model, demo_seeds, progress_bar=progress_bar, seed=seed, **sft)
                else:
                    clone_scene_plans(model, [navsim_scenes[i] for i in demo_seeds], progress_bar, seed=seed, **sft)
            model.save(os.path.join(out, "sft.zip"))
    if os.path.exists(os.path.join(out, "sft.zip")):
        paths["sft"] = os.path.join(out, "sft.zip")

    total = schedule_timesteps(stages, len(rl_seeds), model.group_size, model.batch_size)
    schedule = StageScheduleCallback(stages, save_dir=out, verbose=verbose)
    callbacks: list[Any] = [schedule]
    checkpoint = os.path.join(out, CHECKPOINT)
    if config.get("checkpoint_every"):
        callbacks.append(PeriodicCheckpoint(checkpoint, int(config["checkpoint_every"]), verbose=verbose))
    finished = bool((model.schedule_state or {}).get("done")) and start is not None
    with graceful_interrupt() as flag:
        callbacks.append(StopOnInterrupt(flag))
        if not finished:
            resumed = start is not None and model.num_timesteps > 0
            budget = total - model.num_timesteps if resumed else total
            model.learn(
                max(1, budget),
                callback=callbacks,
                progress_bar=progress_bar,
                tb_log_name=name,
                reset_num_timesteps=not resumed,
            )
    if flag.requested:
        model.save(checkpoint)
        venv.close()
        raise Interrupted(
            f"interrupted at timestep {model.num_timesteps} in {stage_summary(schedule)}: saved {checkpoint}; "
            f"continue with: sb3-rtw train --resume {out}",
            checkpoint,
        )
    paths["final"] = os.path.join(out, "final.zip")
    model.save(paths["final"])
    for stage_zip in stage_zips:
        path = os.path.join(out, stage_zip)
        if os.path.exists(path):
            paths[stage_zip[: -len(".zip")]] = path
    transitions = (model.schedule_state or {}).get("transitions", [])
    result: dict[str, Any] = {
        "paths": paths,
        "transitions": [(str(n), int(t)) for n, t in transitions],
        "num_timesteps": int(model.num_timesteps),
        "total_timesteps": int(total),
    }
    eval_cfg = config.get("eval")
    if eval_cfg:
        with no_traceback_on_interrupt(f"the evaluation (the checkpoints are saved; sb3-rtw train --resume {out} evaluates)"):
            rows = suite_table(
                {name: model}, suite=eval_cfg.get("suite", "navtest"), n_scenes=eval_cfg.get("n_scenes"),
                progress_bar=progress_bar, scenes=navsim_scenes,
            )  # fmt: skip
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
