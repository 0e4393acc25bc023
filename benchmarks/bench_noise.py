"""The plans a Gaussian planner samples: independent noise per pose against noise smooth in time, side by side.

One SFT (behaviour cloning of ``--sft-scenes`` human plans of the train split, the demo's settings) fits the mean of
a ``RunWalkPolicy``; the fitted mean is the same for every noise model. Each noise model then gets that mean and its
own maximum-likelihood noise scale on the same demonstrations (:func:`sb3_rtw.sft.fit_noise_scale`), and samples
``--samples`` plans for each of the first ``--scenes`` navtest scenes, which rtw_drive scores (LQR tracking
included). Printed per noise model: the mean sub-scores of the sampled plans (x 100), the mean within-scene standard
deviation of their PDMS (the signal a GRPO group compares), the best-of-group PDMS, and how far the sampled
endpoints spread (mean distance from the deterministic plan's endpoint, m); the deterministic plan's row comes first.

    .venv/bin/python benchmarks/bench_noise.py                    # independent vs smooth, orders 1, 2, 3
    .venv/bin/python benchmarks/bench_noise.py --scenes 512 --seed 1
"""

from __future__ import annotations

import argparse
import time
import types

import numpy as np
import rtw_drive
import torch as th

from sb3_rtw.experiments.common import default_policy_kwargs
from sb3_rtw.experiments.evaluation import subset_observations
from sb3_rtw.policies.gaussian import RunWalkPolicy
from sb3_rtw.sft import behaviour_cloning, collect_demonstrations, fit_noise_scale

KEYS = ("nc", "dac", "ep", "ttc", "comfort", "pdms")


def sample_scores(policy: RunWalkPolicy, scenes: list, obs: np.ndarray, samples: int, seed: int) -> dict[str, float]:
    """Score ``samples`` sampled plans per scene; the sub-score means, PDMS spread, best-of-group, endpoint spread."""
    th.manual_seed(seed)
    obs_t = th.as_tensor(np.repeat(obs, samples, axis=0))
    with th.no_grad():
        plans = policy.sample(obs_t)[1].numpy().astype(np.float64).reshape(len(scenes), samples, 8, 3)
        mean_plan = policy.sample(th.as_tensor(obs), deterministic=True)[1].numpy()
    scores = rtw_drive.score(scenes, plans, on_invalid="zero")
    row = {k: 100.0 * float(np.mean(scores[k])) for k in KEYS}
    row["pdms_std"] = 100.0 * float(np.mean(np.std(scores["pdms"], axis=1, ddof=1)))
    row["best_of_group"] = 100.0 * float(np.mean(np.max(scores["pdms"], axis=1)))
    row["endpoint_spread"] = float(np.mean(np.linalg.norm(plans[:, :, -1, :2] - mean_plan[:, None, -1, :2], axis=-1)))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sft-scenes", type=int, default=4096, help="train scenes cloned (default 4096)")
    parser.add_argument("--sft-epochs", type=int, default=30, help="SFT epochs (default 30)")
    parser.add_argument("--scenes", type=int, default=256, help="navtest scenes sampled (default 256)")
    parser.add_argument("--samples", type=int, default=8, help="plans sampled per scene (default 8, a GRPO group)")
    parser.add_argument("--orders", type=int, nargs="+", default=[1, 2, 3], help="smooth-noise orders (default 1 2 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the SFT and of the samples")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    th.manual_seed(args.seed)
    t0 = time.perf_counter()

    env = rtw_drive.DrivingEnv(suite="train")
    seeds = rtw_drive.suite_seeds("train")[: args.sft_scenes]
    obs, actions = collect_demonstrations(env, seeds)
    n_val = max(1, len(seeds) // 20)
    kwargs = default_policy_kwargs("gaussian")
    models = {"independent": dict(noise="independent")}
    models.update({f"smooth, order {k}": dict(noise="smooth", noise_order=k) for k in args.orders})
    policies = {
        name: RunWalkPolicy(env.observation_space, env.action_space, lambda _: 1e-3, **kwargs, **extra)
        for name, extra in models.items()
    }
    first = next(iter(policies.values()))
    behaviour_cloning(
        types.SimpleNamespace(policy=first, seed=args.seed),
        obs[n_val:],
        actions[n_val:],
        epochs=args.sft_epochs,
        progress_bar=False,
        validation=(obs[:n_val], actions[:n_val]),
        seed=args.seed,
        l2_dims=2,
        reanchor=False,
    )
    for policy in policies.values():
        policy.load_state_dict(first.state_dict())
        fit_noise_scale(policy, obs[n_val:], actions[n_val:])
        policy.set_training_mode(False)
    print(f"SFT on {len(seeds) - n_val} plans done in {time.perf_counter() - t0:.0f} s")

    scenes, eval_obs = subset_observations("navtest", rtw_drive.suite_seeds("navtest")[: args.scenes])
    with th.no_grad():
        plans = first.sample(th.as_tensor(eval_obs), deterministic=True)[1].numpy().astype(np.float64)
    det = rtw_drive.score(scenes, plans[:, None], on_invalid="zero")
    rows = {"deterministic plan": {k: 100.0 * float(np.mean(det[k])) for k in KEYS}}
    for name, policy in policies.items():
        rows[f"sampled, {name}"] = sample_scores(policy, scenes, eval_obs, args.samples, args.seed)

    cols = (*KEYS, "pdms_std", "best_of_group", "endpoint_spread")
    print(f"\nnavtest, first {args.scenes} scenes, {args.samples} samples per scene, SFT seed {args.seed}:\n")
    print("| plans | " + " | ".join(cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for name, row in rows.items():
        cells = [f"{row[c]:.2f}" if c == "endpoint_spread" else f"{row[c]:.1f}" for c in cols if c in row]
        cells += ["" for c in cols if c not in row]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
