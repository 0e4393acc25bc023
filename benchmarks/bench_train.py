"""Training throughput on rtw_drive: env samples per second for GRPO and SB3 PPO, measured in one run.

Both algorithms train the same policy network (``net_arch`` hidden layers; PPO adds its critic, GRPO has none)
on the same ``DrivingVecEnv`` (``--n-envs`` sub-envs over the same ``--n-scenes`` train scenes, scene caches
warmed before timing) for the same number of env samples, each in its own forked process so that the peak
memory (``ru_maxrss``) is per algorithm. GRPO takes ``group_size * batch_size`` samples per update (one
epoch, one minibatch); "PPO matched" takes the same samples per update with the same optimisation (one
epoch, one minibatch), "PPO default" uses SB3's defaults (10 epochs, minibatch 64).

``--compare COMMIT`` also runs every algorithm on that commit's tree (exported with ``git archive``; each run
in its own process with that tree first on ``PYTHONPATH``), interleaved with this tree's runs, and prints the
ratio of the samples/s per algorithm (wall and per CPU second); ``--compare-n-envs`` gives that tree its own
number of sub-envs (e.g. 64, every experiment's default before a rollout was scored in one call).

    .venv/bin/python benchmarks/bench_train.py
    .venv/bin/python benchmarks/bench_train.py --samples 8192 --n-envs 128
    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python benchmarks/bench_train.py --algos GRPO "PPO matched" \\
        --compare 329996e --compare-n-envs 64
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch as th


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


ROOT = Path(__file__).resolve().parent.parent


def _worker(algo: str, args: argparse.Namespace) -> dict:
    th.set_num_threads(args.threads)
    from rtw_drive import DrivingVecEnv, make_scenes, suite_seeds
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    from sb3_rtw import GRPO

    scenes = make_scenes("train", suite_seeds("train")[: args.n_scenes])
    env = DrivingVecEnv(args.n_envs, scenes=scenes)
    # warm the per-scene caches (reference proposals, polygons) so that timing sees steady-state scoring
    seeds = env.query_seeds
    for start in range(0, len(seeds), args.n_envs):
        chunk = [int(s) for s in seeds[start : start + args.n_envs]]
        env._seeds = chunk + [chunk[0]] * (args.n_envs - len(chunk))
        env.reset()
        env.step(np.stack([env.action_space.sample() for _ in range(args.n_envs)]))

    per_update = args.group_size * args.batch_size
    net = list(args.net_arch)
    if algo == "GRPO":
        model = GRPO(
            "RunWalkPolicy", env, group_size=args.group_size, batch_size=args.batch_size, n_epochs=1, beta=0.04, seed=0,
            device="cpu", policy_kwargs=dict(net_arch=net, action_scale="box"),
        )  # fmt: skip
    else:
        n_steps = max(1, per_update // args.n_envs)
        extra = dict(n_epochs=1, batch_size=n_steps * args.n_envs) if algo == "PPO matched" else {}
        model = PPO(
            "MlpPolicy", env, n_steps=n_steps, seed=0, device="cpu",
            policy_kwargs=dict(net_arch=dict(pi=net, vf=net)), **extra,
        )  # fmt: skip
    model.set_logger(Logger(folder=None, output_formats=[]))  # the same silent logger for both (no tempdir/SB3-* folder)
    model.learn(per_update)  # one update untimed: allocations, first backward
    baseline = _rss_mib()
    start, cpu_start = time.perf_counter(), time.process_time()
    model.learn(args.samples, reset_num_timesteps=True)
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    samples = model.num_timesteps
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return dict(algo=algo, samples=samples, seconds=seconds, cpu_seconds=cpu_seconds, peak_mib=peak, baseline_mib=baseline)


def _export(commit: str) -> tuple[str, str]:
    """The tree of ``commit`` in a temporary folder (git archive); returns (folder, short hash)."""
    short = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", commit], check=True, capture_output=True,
                           text=True).stdout.strip()  # fmt: skip
    folder = tempfile.mkdtemp(prefix=f"bench_train_{short}_")
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)
    return folder, short


def _run(tree: str, algo: str, argv: list[str]) -> dict:
    """One algorithm in a fresh process importing ``tree`` (its peak memory is its own)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([tree, os.path.join(tree, "envs")]))
    cmd = [sys.executable, str(Path(__file__).resolve()), *argv, "--single", algo]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, cwd=tempfile.gettempdir()).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=4096)
    parser.add_argument("--n-envs", type=int, default=None,
                        help="DrivingVecEnv sub-envs (default: group size x batch size, one scorer call per rollout, as the "
                             "experiments train)")  # fmt: skip
    parser.add_argument("--n-scenes", type=int, default=64)
    parser.add_argument("--group-size", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--algos", nargs="+", default=["GRPO", "PPO matched", "PPO default"])
    parser.add_argument("--rounds", type=int, default=3, help="interleaved repetitions; the median is reported")
    parser.add_argument("--compare", default=None, metavar="COMMIT", help="also run that commit's tree, interleaved")
    parser.add_argument("--compare-n-envs", type=int, default=None, metavar="N",
                        help="the compared commit's sub-envs (default: --n-envs; 64 before one-call rollouts)")  # fmt: skip
    parser.add_argument("--single", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.n_envs is None:
        args.n_envs = args.group_size * args.batch_size
    if args.single is not None:
        print(json.dumps(_worker(args.single, args)))
        return
    argv = [a for a in sys.argv[1:]]
    for option in ("--compare", "--compare-n-envs", "--n-envs"):
        if option in argv:
            k = argv.index(option)
            del argv[k : k + 2]
    tree_argv = {str(ROOT): [*argv, "--n-envs", str(args.n_envs)]}
    compare_n_envs = args.n_envs if args.compare_n_envs is None else args.compare_n_envs

    trees = [("this tree", str(ROOT))]
    folder = None
    if args.compare:
        folder, short = _export(args.compare)
        trees.append((short, folder))
        tree_argv[folder] = [*argv, "--n-envs", str(compare_n_envs)]
    runs: dict[tuple[str, str], list[dict]] = {(t, algo): [] for t, _ in trees for algo in args.algos}
    try:
        for _ in range(args.rounds):  # interleaved, so that a change of machine load hits every run alike
            for algo in args.algos:
                for name, tree in trees:
                    runs[(name, algo)].append(_run(tree, algo, tree_argv[tree]))
    finally:
        if folder:
            subprocess.run(["rm", "-rf", folder], check=False)
    by_tree: dict[str, list[dict]] = {name: [] for name, _ in trees}
    for (name, _), algo_runs in runs.items():
        algo_runs.sort(key=lambda r: r["samples"] / r["seconds"])
        median = dict(algo_runs[len(algo_runs) // 2])
        median["peak_mib"] = max(r["peak_mib"] for r in algo_runs)
        by_tree[name].append(median)
    for name, results in by_tree.items():
        print(f"--- {name}")
        _report(args, results, args.n_envs if name == "this tree" else compare_n_envs)
    if args.compare:
        (new_name, new), (old_name, old) = by_tree.items()
        for a, b in zip(new, old, strict=True):
            ratio = (a["samples"] / a["seconds"]) / (b["samples"] / b["seconds"])
            cpu_ratio = (a["samples"] / a["cpu_seconds"]) / (b["samples"] / b["cpu_seconds"])
            print(f"{a['algo']} samples/s, {new_name} / {old_name}: {ratio:.2f}x wall, {cpu_ratio:.2f}x per CPU second")


def _report(args: argparse.Namespace, results: list[dict], n_envs: int) -> None:
    print(
        f"rtw_drive DrivingVecEnv: {n_envs} envs, {args.n_scenes} scenes, {args.samples} samples, "
        f"net_arch {args.net_arch}, {args.group_size * args.batch_size} samples per update, {args.threads} thread(s), "
        f"median of {args.rounds} interleaved rounds"
    )
    print("| algorithm | samples | seconds | samples/s | per CPU second | peak RSS MiB | RSS growth in learn MiB |")
    print("|-----------|---------|---------|-----------|----------------|--------------|-------------------------|")
    for r in results:
        rate = r["samples"] / r["seconds"]
        r["rate"] = rate
        growth = r["peak_mib"] - r["baseline_mib"]
        print(
            f"| {r['algo']} | {r['samples']} | {r['seconds']:.2f} | {rate:.0f} | {r['samples'] / r['cpu_seconds']:.0f} "
            f"| {r['peak_mib']:.0f} | {max(growth, 0):.0f} |"
        )
    by_algo = {r["algo"]: r for r in results}
    if "GRPO" in by_algo:
        for other in ("PPO matched", "PPO default"):
            if other in by_algo:
                print(f"GRPO / {other} samples/s: {by_algo['GRPO']['rate'] / by_algo[other]['rate']:.2f}x")


if __name__ == "__main__":
    main()
