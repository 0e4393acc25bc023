"""Run-then-Walk on your own environment: all it needs is the metrics contract.

sb3_rtw's rewards never look at the driving simulator: they read ``info["metrics"]``, a flat mapping
with the keys of ``rtw_drive.METRIC_KEYS`` (docs/scoring.md section 8). Any env that scores an action and
fills that mapping can be trained with ``StageScheduleCallback(recipes.run_then_walk())``.

Here a point robot in a corridor plans 8 waypoints (one every 0.5 s) towards the far end, past a
circular obstacle. The env scores the plan with its own simple rules:

- ``nc``: 0 if a waypoint (or the segment to it) enters the obstacle, else 1;
- ``dac``: 0 if a waypoint leaves the corridor ``|y| <= 3``, else 1;
- ``ep``: progress along x, divided by the expert's;
- ``ttc``: 0 if the plan passes within 1 m of the obstacle's edge, else 1;
- ``comfort``: 0 if a step changes speed by more than 2 m/s, else 1;
- ``pdms`` = nc * dac * (5 ep + 5 ttc + 2 comfort) / 12, as in NAVSIM;
- ``endpoint_l1``: L1 distance between the last waypoint and the expert's (the Walk reward's input),
  plus the L2 errors at 1 / 2 / 3 s; the keys it has no notion of (lane keeping, lights, ...) are 1.

The expert plan (what SFT clones) is in the reset info under ``"human_plan"``; it detours around the
obstacle at a modest speed. The env resets deterministically from its seed, so GRPO replays groups by seed.

Usage: ``python examples/custom_scoring_env.py [--timesteps N] [--sft-epochs E]``
(the budget can also be set with the ``RTW_EXAMPLE_TIMESTEPS`` environment variable).
"""

from __future__ import annotations

import argparse
import os

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_rtw import GRPO, StageScheduleCallback, recipes
from sb3_rtw.sft import behaviour_cloning, collect_demonstrations
from sb3_rtw.stages import schedule_timesteps

METRIC_KEYS = (
    "nc", "dac", "ddc", "tlc", "ep", "ttc", "comfort", "lk", "hc", "ec", "pdms", "epdms",
    "endpoint_l1", "l2_1s", "l2_2s", "l2_3s", "collision_1s", "collision_2s", "collision_3s",
)  # fmt: skip
T = np.arange(1, 9) * 0.5  # waypoint times (s)
HALF_WIDTH = 3.0  # corridor half width (m)


class CorridorPlanningEnv(gym.Env):
    """One-step env: observe the obstacle and the speed limit, submit 8 (x, y) waypoints, get them scored.

    Observation (5,): obstacle x / 20, obstacle y / 3, obstacle radius, speed limit / 10, 1.
    Action: Box (8, 2), waypoints in metres. Reward: PDMS (replaced by the stage reward during training).
    """

    def __init__(self, n_queries: int = 512):
        self.observation_space = spaces.Box(-np.inf, np.inf, (5,), np.float32)
        low = np.stack([np.full(8, -2.0), np.full(8, -HALF_WIDTH - 2)], axis=1).astype(np.float32)
        high = np.stack([T * 15.0, np.full(8, HALF_WIDTH + 2)], axis=1).astype(np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        #: the finite set of queries GRPO iterates in epochs
        self.query_seeds = np.arange(n_queries)
        self._query = (np.zeros(2), 1.0, 8.0)

    def _make_query(self, seed: int) -> tuple[np.ndarray, float, float]:
        rng = np.random.default_rng(seed)
        centre = np.array([rng.uniform(12.0, 30.0), rng.uniform(-1.5, 1.5)])
        return centre, float(rng.uniform(0.8, 1.6)), float(rng.uniform(6.0, 11.0))

    def expert_plan(self) -> np.ndarray:
        """Drive at 80% of the limit, passing the obstacle on its wider side with a 1.5 m margin."""
        centre, radius, limit = self._query
        x = 0.8 * limit * T
        side = -1.0 if centre[1] > 0 else 1.0
        target = np.clip(centre[1] + side * (radius + 1.5), -HALF_WIDTH + 0.5, HALF_WIDTH - 0.5)
        blend = np.exp(-(((x - centre[0]) / 8.0) ** 2))
        return np.stack([x, target * blend], axis=1).astype(np.float32)

    def _obs(self) -> np.ndarray:
        centre, radius, limit = self._query
        return np.array([centre[0] / 20.0, centre[1] / 3.0, radius, limit / 10.0, 1.0], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        query = int(seed) if seed is not None else int(self.np_random.integers(len(self.query_seeds)))
        self._query = self._make_query(query)
        return self._obs(), {"human_plan": self.expert_plan()}

    def score(self, plan: np.ndarray) -> dict[str, float]:
        """The metrics contract for one plan (8, 2)."""
        centre, radius, limit = self._query
        expert = self.expert_plan()
        path = np.concatenate([np.zeros((1, 2)), plan])
        dense = np.concatenate([path[i] + np.linspace(0, 1, 10)[:, None] * (path[i + 1] - path[i]) for i in range(8)])
        clearance = np.linalg.norm(dense - centre, axis=1).min() - radius
        nc = float(clearance > 0)
        dac = float(np.all(np.abs(plan[:, 1]) <= HALF_WIDTH))
        progress = max(0.0, float(plan[-1, 0]))
        ep = min(1.0, progress / max(float(expert[-1, 0]), 1e-6))
        speeds = np.linalg.norm(np.diff(path, axis=0), axis=1) / 0.5
        ttc = float(clearance > 1.0)
        comfort = float(np.all(np.abs(np.diff(speeds)) <= 2.0) and speeds.max() <= 1.2 * limit)
        pdms = nc * dac * (5 * ep + 5 * ttc + 2 * comfort) / 12
        err = np.linalg.norm(plan - expert, axis=1)
        metrics = dict.fromkeys(METRIC_KEYS, 1.0)
        metrics.update(nc=nc, dac=dac, ep=ep, ttc=ttc, comfort=comfort, pdms=pdms, epdms=pdms)
        metrics.update(endpoint_l1=float(np.abs(plan[-1] - expert[-1]).sum()), l2_1s=float(err[1]), l2_2s=float(err[3]))
        metrics.update(l2_3s=float(err[5]), collision_1s=1 - nc, collision_2s=1 - nc, collision_3s=1 - nc)
        return metrics

    def step(self, action: np.ndarray):
        metrics = self.score(np.asarray(action, dtype=np.float64).reshape(8, 2))
        return self._obs(), metrics["pdms"], True, False, {"metrics": metrics}


def mean_metrics(model: GRPO, env: CorridorPlanningEnv, seeds) -> dict[str, float]:
    """Mean sub-scores of the deterministic plans on held-out queries."""
    rows = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        action, _ = model.predict(obs, deterministic=True)
        rows.append(env.score(action))
    return {k: float(np.mean([r[k] for r in rows])) for k in ("nc", "dac", "ep", "ttc", "pdms", "endpoint_l1")}


def main(timesteps: int | None = None, sft_epochs: int = 30, seed: int = 0) -> dict[str, dict[str, float]]:
    if timesteps is None:
        timesteps = int(os.environ.get("RTW_EXAMPLE_TIMESTEPS", 20_000))
    env = CorridorPlanningEnv()
    model = GRPO(
        "RunWalkPolicy", env, group_size=8, batch_size=32, learning_rate=3e-4, seed=seed,
        policy_kwargs=dict(net_arch=[64, 64], action_scale="box"),
    )  # fmt: skip
    held_out = range(10_000, 10_200)

    # SFT on the expert plans of the training queries, then Run -> Walk
    obs, actions = collect_demonstrations(env, env.query_seeds)
    behaviour_cloning(model, obs, actions, epochs=sft_epochs, batch_size=64, learning_rate=3e-3, progress_bar=False)
    results = {"SFT": mean_metrics(model, CorridorPlanningEnv(), held_out)}
    # a stage epoch is one pass over the 512 queries (512 x group_size timesteps); split the budget 3:2
    epoch = len(env.query_seeds) * model.group_size
    total_epochs = timesteps / epoch
    # the Walk endpoint step (delta, metres) is set to this env's scale: plans here are about 25 m long
    stages = recipes.run_then_walk(run_epochs=0.6 * total_epochs, walk_epochs=0.4 * total_epochs, delta=2.0)
    # stages end between updates: the budget in whole updates, so that Walk runs its full length
    total = schedule_timesteps(stages, len(env.query_seeds), model.group_size, model.batch_size)
    model.learn(total, callback=StageScheduleCallback(stages))
    results["Run -> Walk"] = mean_metrics(model, CorridorPlanningEnv(), held_out)
    for name, metrics in results.items():
        print(f"{name:12s} " + "  ".join(f"{k} {v:.3f}" for k, v in metrics.items()))
    return results


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--timesteps", type=int, default=None, help="GRPO timesteps (default 20000, or $RTW_EXAMPLE_TIMESTEPS)"
    )
    parser.add_argument("--sft-epochs", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.timesteps, args.sft_epochs, args.seed)
