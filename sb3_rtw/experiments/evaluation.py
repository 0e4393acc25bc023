"""Evaluation of models on rtw_drive: NAVSIM-format suite tables, ``sb3-rtw eval``, the fixed-subset evaluator.

- :func:`suite_table` / :func:`navtest_table`: rows Human, Constant velocity and one per model, with
  :func:`rtw_drive.evaluate` (the benchmark's own evaluation);
- :func:`evaluate_model`: ``sb3-rtw eval``, the table of a saved GRPO model;
- :class:`SubsetEvaluator`: the sub-score means of a model's deterministic plans on a fixed set of scenes
  (what the demo evaluates during training for its evolution figure), built on :func:`predict_plans`
  and :func:`score_plans`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rtw_drive

from sb3_rtw.experiments.plotting import markdown_table
from sb3_rtw.grpo import GRPO

#: rows of the demo's final table, in order
TABLE_ROWS = ("Human", "Constant velocity", "SFT", "Run", "Walk")


def subset_observations(suite: str, seeds: Sequence[int]) -> tuple[list[Any], np.ndarray]:
    """Scenes and vector observations of ``seeds`` of ``suite`` (via DrivingEnv.reset, as a planner sees them)."""
    env = rtw_drive.DrivingEnv(suite=suite)
    obs, scenes = [], []
    for seed in seeds:
        o, _ = env.reset(seed=int(seed))
        obs.append(o)
        scenes.append(env.scene)
    env.close()
    return scenes, np.stack(obs)


def predict_plans(model: Any, observations: np.ndarray, batch: int = 1024) -> np.ndarray:
    """Deterministic plans ``(n, 8, 3)`` of an SB3 model for a batch of observations."""
    plans = []
    for start in range(0, len(observations), batch):
        action, _ = model.predict(observations[start : start + batch], deterministic=True)
        plans.append(np.asarray(action, dtype=np.float64).reshape(-1, 8, 3))
    return np.concatenate(plans)


def score_plans(scenes: Sequence[Any], plans: np.ndarray) -> dict[str, np.ndarray]:
    """rtw_drive scores of one plan per scene: every metrics-contract key, shape ``(n,)``."""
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


def suite_table(
    models: Mapping[str, Any], suite: str = "navtest", n_scenes: int | None = None, progress_bar: bool = False,
    scenes: Sequence[Any] | None = None,
) -> dict[str, dict[str, float]]:  # fmt: skip
    """NAVSIM-format rows on a suite with :func:`rtw_drive.evaluate`: Human, Constant velocity, one per model.

    Each row maps the table's keys (``nc dac ep ttc comfort pdms`` as mean x 100, ``epdms`` with the human
    filter on, as NAVSIM v2 reports it) and the open-loop columns to their values; models plan deterministically.
    ``scenes`` (e.g. imported NAVSIM metric caches) replaces the suite.
    """
    rows: dict[str, dict[str, float]] = {}
    for i, (name, model) in enumerate(models.items()):
        where = {"suite": suite} if scenes is None else {"scenes": list(scenes)}
        result = rtw_drive.evaluate(model, n_scenes=n_scenes, name=name, baselines=i == 0, progress_bar=progress_bar, **where)
        for row_name, row in result.rows.items():
            row = dict(row)
            row["epdms_unfiltered"] = row.get("epdms", float("nan"))
            row["epdms"] = row["epdms_filtered"]
            rows[row_name] = row
    return rows


def navtest_table(
    models: Mapping[str, Any], n_scenes: int | None = None, progress_bar: bool = False
) -> dict[str, dict[str, float]]:
    """The NAVSIM-format navtest table: Human, Constant velocity and one row per model.

    Uses :func:`rtw_drive.evaluate` (the benchmark's own evaluation): each model's deterministic plans
    on the first ``n_scenes`` navtest scenes (all 1,024 when None).
    """
    rows = suite_table(models, suite="navtest", n_scenes=n_scenes, progress_bar=progress_bar)
    return {name: rows[name] for name in (*TABLE_ROWS, *models) if name in rows}


def check_suite(suite: str, key: str = "--suite") -> str:
    """``suite`` if it is one of rtw_drive's suites, else a one-line :class:`ConfigError` (with "did you mean")."""
    from sb3_rtw.experiments.config import ConfigError, did_you_mean

    if suite not in rtw_drive.SUITES:
        hint = did_you_mean(suite, rtw_drive.SUITES)
        allowed = ", ".join(repr(name) for name in rtw_drive.SUITES)
        raise ConfigError(key, f"must be one of {allowed}, got {suite!r}{hint}")
    return suite


def check_n_scenes(n_scenes: int | None, suite: str, key: str = "--n-scenes") -> int | None:
    """``n_scenes`` if it is None (all) or in ``[1, size of suite]``, else a one-line :class:`ConfigError`."""
    from sb3_rtw.experiments.config import ConfigError

    size = int(rtw_drive.SUITES[check_suite(suite)])
    if n_scenes is not None and not 1 <= int(n_scenes) <= size:
        raise ConfigError(
            key, f"must be a number of scenes in [1, {size}] ({suite} has {size}; omit it for all), got {n_scenes}"
        )
    return n_scenes


def load_planner_model(path: str, key: str = "model") -> GRPO:
    """A GRPO zip of a planner head trained on rtw_drive's observations, loaded on the CPU.

    Anything else is a one-line :class:`~sb3_rtw.experiments.config.ConfigError` naming ``key`` and what the file
    holds: a file that is no model zip (or a truncated one), another algorithm's policy (an SB3 PPO zip), a model
    trained on another environment's observations or actions.
    """
    from sb3_rtw.experiments.config import ConfigError

    check_planner_zip(path, key)
    try:
        return GRPO.load(path, device="cpu")
    except (ValueError, TypeError, KeyError, RuntimeError) as error:
        raise ConfigError(
            key, f"{path!r} could not be loaded: {str(error).splitlines()[0] if str(error) else type(error).__name__}"
        ) from None


def check_planner_zip(path: str, key: str = "model") -> dict[str, Any]:
    """The ``data`` of a GRPO zip of a planner head for rtw_drive's observations and plans (see
    :func:`load_planner_model` for what is refused, with a one-line ConfigError naming ``key``)."""
    from rtw_drive.env import make_action_space, make_observation_space
    from rtw_drive.observation import OBS_KINDS

    from sb3_rtw.experiments.checkpoints import policy_name, read_model_zip, zip_planner
    from sb3_rtw.experiments.config import ConfigError

    data = read_model_zip(path, key)
    if zip_planner(data) is None:
        raise ConfigError(
            key,
            f"{path!r} holds a {policy_name(data)} model, not a GRPO planner (RunWalkPolicy, TokenPolicy, DiffusionPolicy); "
            "evaluate another SB3 model of rtw_drive with rtw_drive.evaluate(model)",
        )
    space, action = data.get("observation_space"), data.get("action_space")
    kinds = {kind: make_observation_space(kind) for kind in OBS_KINDS}
    if not any(_same_space(space, expected) for expected in kinds.values()):
        raise ConfigError(
            key,
            f"{path!r} was trained on observations {space}, not rtw_drive's "
            f"(vector {kinds['vector'].shape}, bev {kinds['bev'].shape} or dict of both): a model of another environment?",
        )
    if getattr(action, "shape", None) is None or int(np.prod(action.shape)) != int(np.prod(make_action_space().shape)):
        raise ConfigError(key, f"{path!r} plans actions {action}, not rtw_drive's plans {make_action_space().shape}")
    return data


def _same_space(space: Any, expected: Any) -> bool:
    from gymnasium import spaces

    if isinstance(expected, spaces.Dict):
        return (
            isinstance(space, spaces.Dict)
            and set(space.spaces) == set(expected.spaces)
            and all(_same_space(space.spaces[k], v) for k, v in expected.spaces.items())
        )
    return isinstance(space, spaces.Box) and tuple(space.shape) == tuple(expected.shape)


def evaluate_model(
    path: str, suite: str = "navtest", n_scenes: int | None = None, out: str | None = None, progress_bar: bool = False,
    scenes: str | None = None, csv: str | None = None,
) -> dict[str, dict[str, float]]:  # fmt: skip
    """``sb3-rtw eval``: the NAVSIM-format table of a saved GRPO model on a suite (printed, optionally written).

    ``scenes``: NAVSIM metric caches (cache root, metadata CSV, pickle) to evaluate on instead of the suite;
    ``csv``: also write the model's per-token scores there in NAVSIM's result layout (:func:`navsim_csv`).

    The arguments are checked before anything is built: a wrong suite or scene count, or a file that is not a GRPO
    zip of an rtw_drive planner, is a one-line :class:`~sb3_rtw.experiments.config.ConfigError` (``sb3-rtw eval``
    prints it and exits with status 2).
    """
    if scenes is None:
        check_n_scenes(n_scenes, check_suite(suite))
    elif n_scenes is not None and int(n_scenes) < 1:
        from sb3_rtw.experiments.config import ConfigError

        raise ConfigError("--n-scenes", f"must be a positive number of scenes (omit it for all), got {n_scenes}")
    model = load_planner_model(path)
    name = os.path.splitext(os.path.basename(path))[0]
    loaded = None
    if scenes is not None:
        from sb3_rtw.experiments.training import load_scene_source

        loaded = load_scene_source(scenes)[:n_scenes]
        suite = f"{scenes} ({loaded[0].metadata.get('version', 'navsim')})"
    elif csv is not None:
        from sb3_rtw.experiments.config import ConfigError

        raise ConfigError("--csv", "needs --scenes (NAVSIM metric caches): the CSV is NAVSIM's per-token result layout")
    if progress_bar:
        print(f"evaluating {path} on {suite} ({n_scenes or 'all'} scenes; a scene's first scoring builds its caches)")
    rows = suite_table({name: model}, suite=suite, n_scenes=n_scenes, progress_bar=progress_bar, scenes=loaded)
    if csv is not None and loaded is not None:
        navsim_csv(model, loaded, csv)
    table = markdown_table(rows)
    print(f"{suite} ({n_scenes or 'all'} scenes), mean x 100:")
    print(table)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            f.write(table)
    return rows


def navsim_csv(model: Any, scenes: Sequence[Any], path: str) -> dict[str, np.ndarray]:
    """Write a model's deterministic plans' scores on imported NAVSIM scenes in NAVSIM's result layout (a CSV:
    ``token``, ``valid``, one column per sub-score, ``score``; a last row ``average``), atomically."""
    import csv as csv_module

    from rtw_drive.scenes.navsim import NavsimScorer

    from sb3_rtw.experiments.common import atomic_file

    env = rtw_drive.DrivingEnv(scenes=list(scenes))
    obs = np.stack([env.reset(seed=int(seed))[0] for seed in env.query_seeds])
    env.close()
    result = NavsimScorer(list(scenes))(predict_plans(model, obs))
    columns = [c for c in result if c != "token"]
    with atomic_file(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv_module.writer(f)
        writer.writerow(["token", "valid", *columns])
        for i, token in enumerate(result["token"]):
            writer.writerow([token, True, *(repr(float(result[c][i])) for c in columns)])
        writer.writerow(["average", True, *(repr(float(np.mean(result[c]))) for c in columns)])
    return result
