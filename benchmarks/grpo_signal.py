"""What GRPO sees and does from a saved planner (SFT checkpoint): sampled against greedy plans, per-token spread,
and how far a few Run-stage updates move the greedy plan, with the KL and clip statistics of every update.

From the checkpoint, GRPO runs with the PDMS reward (the Run stage) on the first ``--rl-scenes`` train scenes at the
given learning rate, batch and KL weight. Before the first and after every ``--eval-every`` updates, on the first
``--n-eval`` navtest scenes: the sub-scores of the greedy plan and of ``--n-samples`` sampled plans per scene, the
mean distance of a sample to the greedy plan, the within-scene correlation of a sample's PDMS with that distance
(negative: the reward mostly says which samples are least noisy), and the mean shift of the greedy plan since the
start. Then every update's ``train/*`` statistics (KL to the reference per token, clip fraction, gradient norm), and
for token planners the per-token spread of the next-token distribution along the greedy prefix, in bins and in
the units of the tokenised quantity. ``docs/planners.md`` ("Why sb3-rtw 0.1's token head did not move") quotes it.

    .venv/bin/sb3-rtw demo --planner token --out runs/demo_token
    .venv/bin/python benchmarks/grpo_signal.py runs/demo_token/sft.zip --updates 8 --eval-every 4
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
import time

import numpy as np
import rtw_drive
import torch as th
from stable_baselines3.common.logger import configure

from sb3_rtw.experiments.common import train_subset_env
from sb3_rtw.experiments.evaluation import subset_observations
from sb3_rtw.grpo import GRPO

KEYS = ("nc", "dac", "ep", "ttc", "comfort", "pdms")
TRAIN_KEYS = ("kl_ref", "kl_ref_exact", "approx_kl", "clip_fraction", "grad_norm", "entropy")


def _scores(scenes: list, plans: np.ndarray) -> dict[str, np.ndarray]:
    scores = rtw_drive.score(scenes, np.asarray(plans, dtype=np.float64), on_invalid="zero")
    return {k: np.asarray(scores[k]) for k in KEYS}


def evaluate(model: GRPO, scenes: list, obs: np.ndarray, n_samples: int) -> tuple[dict[str, float], np.ndarray]:
    """Greedy and sampled sub-scores (x 100), sample-to-greedy distance and its correlation with PDMS."""
    with th.no_grad():
        obs_t = th.as_tensor(obs)
        greedy = model.policy.sample(obs_t, deterministic=True)[1].numpy()
        samples = np.stack([model.policy.sample(obs_t)[1].numpy() for _ in range(n_samples)], axis=1)
    g, s = _scores(scenes, greedy[:, None]), _scores(scenes, samples)
    out = {f"greedy_{k}": 100 * float(g[k].mean()) for k in KEYS}
    out.update({f"sampled_{k}": 100 * float(s[k].mean()) for k in KEYS})
    dist = np.linalg.norm(samples[..., :2] - greedy[:, None, :, :2], axis=-1).mean(axis=-1)  # (scenes, samples)
    out["sample_to_greedy_m"] = float(dist.mean())
    pc, dc = s["pdms"] - s["pdms"].mean(1, keepdims=True), dist - dist.mean(1, keepdims=True)
    out["corr_pdms_distance"] = float((pc * dc).sum() / np.sqrt((pc**2).sum() * (dc**2).sum() + 1e-12))
    return out, greedy


def token_spread(policy, obs: np.ndarray) -> dict[str, list[float]] | None:
    """Per-token std of the next-token distribution along the greedy prefix (token planners only)."""
    if not hasattr(policy, "logits"):
        return None
    with th.no_grad():
        obs_t = th.as_tensor(obs)
        raw = policy.sample(obs_t, deterministic=True)[0]
        p = th.softmax(policy.logits(obs_t, raw), dim=-1)
        bins = th.arange(p.shape[-1], dtype=p.dtype)
        mean = (p * bins).sum(-1, keepdim=True)
        std = ((p * (bins - mean) ** 2).sum(-1)).sqrt()
    return {
        "std_bins": [round(float(v), 2) for v in std.mean(0)],
        "std_units": [round(float(v), 3) for v in (std * policy.bin_width).mean(0)],
        "p_argmax": [round(float(p.max(-1).values.mean()), 3)],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="a GRPO zip (e.g. the demo's sft.zip)")
    parser.add_argument("--learning-rate", type=float, default=1e-5)
    parser.add_argument("--beta", type=float, default=0.04)
    parser.add_argument("--group-size", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--updates", type=int, default=8)
    parser.add_argument("--eval-every", type=int, default=4)
    parser.add_argument("--rl-scenes", type=int, default=512)
    parser.add_argument("--n-eval", type=int, default=256)
    parser.add_argument("--n-samples", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None, help="also write everything to this JSON file")
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    venv = train_subset_env(64, np.asarray(rtw_drive.suite_seeds("train"))[: args.rl_scenes])
    model = GRPO.load(
        args.model,
        env=venv,
        device="cpu",
        custom_objects={"learning_rate": args.learning_rate, "group_size": args.group_size, "batch_size": args.batch_size},
    )
    model.beta = args.beta
    model.set_random_seed(args.seed)
    model._rng = np.random.default_rng(args.seed)
    if model.ref_policy is None and args.beta > 0:
        model.reanchor_reference()
    logdir = tempfile.mkdtemp(prefix="grpo_signal_")
    model.set_logger(configure(logdir, ["csv"]))

    scenes, obs = subset_observations("navtest", np.asarray(rtw_drive.suite_seeds("navtest"))[: args.n_eval])
    start = time.perf_counter()
    first, greedy0 = evaluate(model, scenes, obs, args.n_samples)
    records = [{"update": 0, **first}]
    spread = {"before": token_spread(model.policy, obs)}
    print(json.dumps(records[-1]), flush=True)
    per_update = args.group_size * args.batch_size
    done = 0
    while done < args.updates:
        n = min(args.eval_every, args.updates - done)
        model.learn(n * per_update, reset_num_timesteps=False)
        done += n
        record, greedy = evaluate(model, scenes, obs, args.n_samples)
        record["greedy_shift_m"] = float(np.linalg.norm(greedy[..., :2] - greedy0[..., :2], axis=-1).mean())
        records.append({"update": done, "seconds": round(time.perf_counter() - start), **record})
        print(json.dumps(records[-1]), flush=True)
    with open(os.path.join(logdir, "progress.csv")) as f:
        rows = list(csv.DictReader(f))
    train = [{k: float(v) for k, v in row.items() if v != "" and k.split("/")[-1] in TRAIN_KEYS} for row in rows]
    for i, row in enumerate(train, start=1):
        print(f"update {i}: " + " ".join(f"{k.split('/')[-1]}={v:.3g}" for k, v in sorted(row.items())))
    spread["after"] = token_spread(model.policy, obs)
    if spread["before"] is not None:
        for when, values in spread.items():
            print(f"token spread {when}: {json.dumps(values)}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"args": vars(args), "records": records, "train": train, "token_spread": spread}, f, indent=1)


if __name__ == "__main__":
    main()
