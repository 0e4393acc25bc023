"""GRPO's TRL / verl switches on rtw_drive (issue 21): dynamic sampling in Walk, GSPO ratios on the token head.

Both parts start from checkpoints this script makes once per planner and caches in ``--out`` (SFT on the first
``--sft-scenes`` train scenes, then a Run stage of ``--run-updates`` updates with the release's GRPO settings scaled
to ``--batch-size`` queries x ``--group-size`` plans and 4 minibatch steps per rollout). The arms of one seed run
one after the other (alternating, so that machine load hits every arm alike), each from the same checkpoint.

``walk``: the Walk stage (gated reward, re-anchored to the Run checkpoint, fresh optimizer) for ``--wall`` seconds
of CPU time per arm (:class:`TimeBudget`: the machine is shared, so wall time is not comparable between arms), today's
Walk (``dynamic_sampling=None``) against ``"filter"`` and ``"resample"``. Reported per arm: updates, env steps,
effective samples (steps with a non-zero advantage, the ones that give a gradient) per CPU second, the share of
constant groups, and the navtest-subset PDMS of the deterministic plan at the end.

``gspo``: the Run stage on the token head for ``--gspo-updates`` updates per arm, ``importance_sampling_level``
``"token"`` against ``"sequence"``: final navtest-subset PDMS, clip fraction, approx KL.

    nice -n 10 .venv/bin/python benchmarks/bench_grpo_switches.py walk --seeds 0 1 2 3 4
    nice -n 10 .venv/bin/python benchmarks/bench_grpo_switches.py gspo --seeds 0 1 2 3 4

Results go to ``<out>/<part>.json`` (every trial) and stdout (mean and a 95 % t-interval per arm, and of the paired
difference to the first arm).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import rtw_drive
import torch as th
from scipy import stats
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_rtw import recipes
from sb3_rtw.experiments.common import PLANNERS, clone_human_plans, default_policy_kwargs, train_subset_env
from sb3_rtw.experiments.evaluation import SubsetEvaluator, subset_observations
from sb3_rtw.grpo import GRPO
from sb3_rtw.schedule import Stage, StageScheduleCallback


class Rows(KVWriter):
    """Keeps every dumped row of the logger."""

    def __init__(self) -> None:
        self.rows: list[dict] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.rows.append(dict(key_values))

    def values(self, key: str) -> list[float]:
        return [float(r[key]) for r in self.rows if key in r]


class TimeBudget(BaseCallback):
    """Stops training once ``seconds`` of this process's CPU time have passed (the rollout in progress is discarded).

    CPU time, not wall time: on a shared machine the wall time an arm gets depends on the other jobs; with one torch
    thread the process's CPU time is what its wall time would be on a quiet core.
    """

    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds = seconds

    def _on_training_start(self) -> None:
        self.start = time.process_time()

    def _on_step(self) -> bool:
        return time.process_time() - self.start < self.seconds


def grpo_kwargs(args: argparse.Namespace) -> dict:
    """The release's settings (recipes.release_grpo_kwargs) scaled to this budget: 4 minibatch steps per rollout."""
    kwargs = recipes.release_grpo_kwargs(learning_rate=args.learning_rate)
    kwargs.update(
        group_size=args.group_size,
        batch_size=args.batch_size,
        minibatch_size=args.batch_size * args.group_size // 4,
    )
    return kwargs


def checkpoints(planner: str, args: argparse.Namespace) -> str:
    """SFT then Run for ``planner`` (made once, cached): the path of the Run checkpoint."""
    folder = os.path.join(args.out, planner)
    run_path = os.path.join(folder, "run_end.zip")
    if os.path.exists(run_path):
        return run_path
    os.makedirs(folder, exist_ok=True)
    env = train_subset_env(args.n_envs, range(args.rl_scenes))
    kwargs = grpo_kwargs(args)
    policy_kwargs = {**default_policy_kwargs(planner), **kwargs.pop("policy_kwargs")}
    model = GRPO(PLANNERS[planner], env, policy_kwargs=policy_kwargs, seed=0, device="cpu", **kwargs)
    t0 = time.perf_counter()
    clone_human_plans(model, range(args.sft_scenes), progress_bar=False, epochs=args.sft_epochs, seed=0)
    model.reanchor_reference()
    model.save(os.path.join(folder, "sft.zip"))
    t1 = time.perf_counter()
    rollout = args.batch_size * args.group_size
    stage = Stage("run", "run", timesteps=args.run_updates * rollout)
    model.learn(args.run_updates * rollout, callback=StageScheduleCallback([stage], save_dir=folder))
    print(f"[{planner}] SFT {t1 - t0:.0f} s, Run {time.perf_counter() - t1:.0f} s -> {run_path}", flush=True)
    return run_path


def load(path: str, seed: int, args: argparse.Namespace, **overrides) -> tuple[GRPO, Rows]:
    env = train_subset_env(args.n_envs, range(args.rl_scenes))
    if args.trial_learning_rate is not None:
        overrides["learning_rate"] = args.trial_learning_rate
    model = GRPO.load(path, env=env, device="cpu", seed=seed, **overrides)
    model.set_random_seed(seed)
    model._rng = np.random.default_rng(seed)
    rows = Rows()
    model.set_logger(Logger(None, [rows]))
    return model, rows


def walk_trial(run_path: str, seed: int, arm: str, evaluate: SubsetEvaluator, args: argparse.Namespace) -> dict:
    mode = None if arm == "none" else arm
    model, rows = load(run_path, seed, args)
    model.schedule_state = None
    stage = Stage(
        "walk",
        "walk",
        timesteps=10**9,
        reward_kwargs={"delta": 10.0, "eta": 0.2},
        reset_optimizer=True,
        dynamic_sampling="off" if mode is None else mode,
    )
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(10**9, callback=[StageScheduleCallback([stage], reanchor_first=True), TimeBudget(args.wall)])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    effective = rows.values("train/effective_samples")
    return {
        "arm": arm,
        "seed": seed,
        "wall_s": wall,
        "cpu_s": cpu,
        "updates": len(effective),
        "updates_with_gradient": int(np.count_nonzero(effective)),
        "timesteps": int(model.num_timesteps),
        "effective_samples": float(np.sum(effective)),
        "effective_samples_per_cpu_s": float(np.sum(effective)) / cpu,
        "frac_reward_zero_std": float(np.mean(rows.values("rollout/frac_reward_zero_std") or [np.nan])),
        "frac_groups_dropped": float(np.mean(rows.values("rollout/frac_groups_dropped") or [0.0])),
        **{f"eval_{k}": v for k, v in evaluate(model).items()},
    }


def gspo_trial(run_path: str, seed: int, arm: str, evaluate: SubsetEvaluator, args: argparse.Namespace) -> dict:
    model, rows = load(run_path, seed, args, importance_sampling_level=arm)
    model.schedule_state = None
    rollout = args.batch_size * args.group_size
    t0 = time.perf_counter()
    stage = Stage("run", "run", timesteps=args.gspo_updates * rollout)
    model.learn(args.gspo_updates * rollout, callback=StageScheduleCallback([stage]))
    return {
        "arm": arm,
        "seed": seed,
        "wall_s": time.perf_counter() - t0,
        "updates": len(rows.values("train/loss")),
        "clip_fraction": float(np.mean(rows.values("train/clip_fraction"))),
        "clip_ratio_low": float(np.mean(rows.values("train/clip_ratio_low"))),
        "clip_ratio_high": float(np.mean(rows.values("train/clip_ratio_high"))),
        "approx_kl": float(np.mean(rows.values("train/approx_kl"))),
        **{f"eval_{k}": v for k, v in evaluate(model).items()},
    }


def interval(values: list[float]) -> str:
    values = np.asarray(values, dtype=np.float64)
    if len(values) < 2:
        return f"{values.mean():.4g}"
    half = stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values))
    return f"{values.mean():.4g} +- {half:.2g}"


def report(trials: list[dict], arms: list[str], keys: list[str]) -> None:
    for key in keys:
        if not all(key in t for t in trials):  # results of an older version of this script
            continue
        by_arm = {arm: [t[key] for t in trials if t["arm"] == arm] for arm in arms}
        line = "  ".join(f"{arm}: {interval(v)}" for arm, v in by_arm.items() if v)
        print(f"{key:28s} {line}")
        base = by_arm[arms[0]]
        for arm in arms[1:]:
            other = by_arm[arm]
            n = min(len(base), len(other))
            if n >= 2:
                print(f"{'':28s} {arm} - {arms[0]} (paired, n={n}): {interval(np.subtract(other[:n], base[:n]))}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("part", choices=("walk", "gspo"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", default="runs/bench_grpo_switches")
    parser.add_argument("--n-envs", type=int, default=64)
    parser.add_argument("--sft-scenes", type=int, default=512)
    parser.add_argument("--sft-epochs", type=int, default=10)
    parser.add_argument("--rl-scenes", type=int, default=128)
    parser.add_argument("--group-size", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--learning-rate", type=float, default=1e-5)
    parser.add_argument("--run-updates", type=int, default=16)
    parser.add_argument("--wall", type=float, default=30.0, help="walk: seconds of CPU time per arm (see TimeBudget)")
    parser.add_argument("--gspo-updates", type=int, default=16)
    parser.add_argument("--eval-scenes", type=int, default=128)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--trial-learning-rate", type=float, help="the trials' learning rate (default: the checkpoint's)")
    parser.add_argument("--tag", default="", help="suffix of the results file <part><tag>.json")
    parser.add_argument("--report-only", action="store_true", help="print the summary of <out>/<part><tag>.json")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    arms = ["none", "filter", "resample"] if args.part == "walk" else ["token", "sequence"]
    if args.part == "walk":
        keys = ["updates", "effective_samples_per_cpu_s", "frac_reward_zero_std", "frac_groups_dropped", "eval_pdms", "wall_s"]
    else:
        keys = ["clip_fraction", "clip_ratio_low", "clip_ratio_high", "approx_kl", "eval_pdms", "wall_s"]
    if args.report_only:
        with open(os.path.join(args.out, f"{args.part}{args.tag}.json")) as f:
            saved = json.load(f)
        print("start:", json.dumps(saved.get("start")))
        report(saved["trials"], arms, keys)
        return

    planner = "gaussian" if args.part == "walk" else "token"
    run_path = checkpoints(planner, args)
    evaluate = SubsetEvaluator(*subset_observations("navtest", rtw_drive.suite_seeds("navtest")[: args.eval_scenes]))
    start = evaluate(GRPO.load(run_path, device="cpu"))
    print(json.dumps({"start_checkpoint": run_path, **{f"eval_{k}": v for k, v in start.items()}}), flush=True)
    trial = walk_trial if args.part == "walk" else gspo_trial
    trials = []
    for seed in args.seeds:
        for arm in arms:
            result = trial(run_path, seed, arm, evaluate, args)
            trials.append(result)
            print(json.dumps(result), flush=True)
            with open(os.path.join(args.out, f"{args.part}{args.tag}.json"), "w") as f:
                json.dump({"args": vars(args), "start": start, "trials": trials}, f, indent=1)
    report(trials, arms, keys)


if __name__ == "__main__":
    main()
