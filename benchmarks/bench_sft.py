"""How much the SFT checkpoint depends on luck: its navtest table over seeds and torch thread counts, per planner head.

For every head, seed and thread count: behaviour cloning with the demo's settings (``--sft-scenes`` human plans of
the train split, 5 % held out, ``--epochs`` epochs, batch 256, learning rate 1e-3; by default a cosine decay and the
epoch of best held-out L2 kept, :func:`sb3_rtw.sft.behaviour_cloning`), then the deterministic plans on the first
``--scenes`` navtest scenes. Printed: per head and thread count the mean, standard deviation and range over seeds of
NC, DAC, EP, C and PDMS, and per head the largest change of a seed's PDMS between thread counts next to the seed
spread. ``--old`` runs the previous SFT (constant learning rate, one shared learned noise scale, last epoch kept)
for comparison.

    .venv/bin/python benchmarks/bench_sft.py                                  # gaussian, seeds 0-4, threads 1 and 2
    .venv/bin/python benchmarks/bench_sft.py --heads diffusion --seeds 0 1 2 3 4
    .venv/bin/python benchmarks/bench_sft.py --old --threads 1 2
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import rtw_drive
import torch as th

from sb3_rtw.experiments.common import PLANNERS, default_policy_kwargs
from sb3_rtw.experiments.evaluation import subset_observations
from sb3_rtw.grpo import GRPO
from sb3_rtw.sft import behaviour_cloning, collect_demonstrations

KEYS = ("nc", "dac", "ep", "comfort", "pdms")


def sft_scores(head: str, seed: int, threads: int, data: tuple, evaluation: tuple, args: argparse.Namespace) -> dict:
    """SFT of one head with one seed and thread count; the navtest means (x 100) of its deterministic plans."""
    (obs, actions), (scenes, eval_obs) = data, evaluation
    th.set_num_threads(threads)
    th.manual_seed(seed)
    env = rtw_drive.DrivingVecEnv(8, scenes=scenes[:8])
    policy_kwargs = default_policy_kwargs(head)
    if args.old and head == "gaussian":
        policy_kwargs["noise"] = "independent"
    model = GRPO(PLANNERS[head], env, policy_kwargs=policy_kwargs, seed=seed)
    n_val = max(1, len(obs) // 20)
    old = dict(lr_schedule="constant", fit_log_std=False, restore_best=False) if args.old else {}
    if args.lr_schedule is not None:
        old["lr_schedule"] = args.lr_schedule
    start = time.perf_counter()
    history = behaviour_cloning(
        model,
        obs[n_val:],
        actions[n_val:],
        epochs=args.epochs,
        batch_size=256,
        learning_rate=1e-3,
        progress_bar=False,
        validation=(obs[:n_val], actions[:n_val]),
        seed=seed,
        l2_dims=2,
        **old,
    )
    seconds = time.perf_counter() - start
    plans, _ = model.predict(eval_obs, deterministic=True)
    scores = rtw_drive.score(scenes, np.asarray(plans, dtype=np.float64)[:, None], on_invalid="zero")
    row = {k: 100.0 * float(np.mean(scores[k])) for k in KEYS}
    row.update(seconds=seconds, best_epoch=history.get("best_epoch"), val_l2=min(history["val_l2"]))
    env.close()
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--heads", nargs="+", default=["gaussian"], choices=sorted(PLANNERS), help="planner heads")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="seeds (default 0-4)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts (default 1 2)")
    parser.add_argument("--sft-scenes", type=int, default=4096, help="train scenes cloned (default 4096)")
    parser.add_argument("--epochs", type=int, default=30, help="SFT epochs (default 30, the demo's)")
    parser.add_argument("--scenes", type=int, default=1024, help="navtest scenes evaluated (default all 1024)")
    schedules = ("cosine", "constant", "decay")
    parser.add_argument("--lr-schedule", choices=schedules, default=None, help="the SFT's schedule (default: its default)")
    parser.add_argument("--old", action="store_true", help="the previous SFT: constant rate, learned scale, last epoch")
    args = parser.parse_args()
    t0 = time.perf_counter()
    data = collect_demonstrations(rtw_drive.DrivingEnv(suite="train"), rtw_drive.suite_seeds("train")[: args.sft_scenes])
    evaluation = subset_observations("navtest", rtw_drive.suite_seeds("navtest")[: args.scenes])
    results: dict[tuple[str, int, int], dict] = {}
    for head in args.heads:
        for threads in args.threads:
            for seed in args.seeds:
                row = sft_scores(head, seed, threads, data, evaluation, args)
                results[head, threads, seed] = row
                shown = " ".join(f"{k} {row[k]:.1f}" for k in KEYS)
                print(
                    f"{head} threads {threads} seed {seed}: {shown} (best epoch {row['best_epoch']}, {row['seconds']:.0f} s)"
                )

    label = "previous SFT" if args.old else "SFT"
    print(f"\n{label}, navtest first {args.scenes} scenes, seeds {args.seeds}: mean ± std [min, max] over seeds\n")
    print("| head | threads | " + " | ".join(k.upper() if k != "comfort" else "C" for k in KEYS) + " |")
    print("|---|---:|" + "---:|" * len(KEYS))
    for head in args.heads:
        for threads in args.threads:
            cells = []
            for k in KEYS:
                v = np.array([results[head, threads, s][k] for s in args.seeds])
                cells.append(f"{v.mean():.1f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.1f} [{v.min():.1f}, {v.max():.1f}]")
            print(f"| {head} | {threads} | " + " | ".join(cells) + " |")
    if len(args.threads) > 1:
        print()
        for head in args.heads:
            per_seed = np.array([[results[head, t, s]["pdms"] for s in args.seeds] for t in args.threads])
            moved = np.abs(per_seed - per_seed[0]).max()
            mean_moved = abs(per_seed.mean(axis=1) - per_seed[0].mean()).max()
            spread = per_seed[0].max() - per_seed[0].min()
            print(
                f"{head}: largest change of a seed's PDMS between thread counts {moved:.1f}, of the mean over seeds "
                f"{mean_moved:.1f}; seed range with {args.threads[0]} thread(s) {spread:.1f}"
            )
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
