"""Run-then-Walk GRPO on rtw_drive in a few lines, from scratch (the README quick start starts from SFT).

.. code-block:: python

    import rtw_drive
    from sb3_rtw import GRPO, StageScheduleCallback, recipes
    from sb3_rtw.stages import schedule_timesteps

    env = rtw_drive.DrivingVecEnv(num_envs=64, suite="train")
    model = GRPO("RunWalkPolicy", env, policy_kwargs=dict(action_scale="box"))
    stages = recipes.run_then_walk()
    total = schedule_timesteps(stages, len(env.query_seeds), model.group_size, model.batch_size)
    model.learn(total, callback=StageScheduleCallback(stages, save_dir="runs/rtw"))

``recipes.run_then_walk()`` is 3 Run epochs (PDMS reward, KL to the starting policy) then 2 Walk epochs
(gated endpoint-and-safety reward, KL to the Run checkpoint); an epoch is one pass over the env's query
seeds (the 4,096 train scenes), 8 plans per scene. ``schedule_timesteps`` gives the budget in whole
updates (``epochs x scenes x group_size`` is too short when ``batch_size`` queries do not divide an epoch:
the last stage would be cut short and its checkpoint never written). The callback wraps the env with the
stage rewards itself and stops training when Walk ends. Here the policy starts from scratch; ``sb3-rtw demo`` starts it
from an SFT checkpoint as the paper does.

Usage: ``python examples/run_then_walk.py [--scenes N] [--timesteps T] [--out DIR]``. ``--scenes`` limits
the train split to its first N scenes (so that an epoch is shorter); ``RTW_EXAMPLE_SCENES`` and
``RTW_EXAMPLE_TIMESTEPS`` set the same from the environment (the tests use a tiny budget).
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import rtw_drive

from sb3_rtw import GRPO, StageScheduleCallback, recipes
from sb3_rtw.stages import schedule_timesteps


def main(
    scenes: int | None = None, timesteps: int | None = None, out: str = "runs/run_then_walk_example", seed: int = 0
) -> GRPO:
    scenes = scenes or int(os.environ.get("RTW_EXAMPLE_SCENES", 0)) or None
    if scenes is None:
        env = rtw_drive.DrivingVecEnv(num_envs=64, suite="train")
    else:
        # the first `scenes` scenes of the train split: same scene objects, shorter epochs
        train = rtw_drive.DrivingEnv(suite="train")
        subset = [train.get_scene(int(s)) for s in np.asarray(rtw_drive.suite_seeds("train"))[:scenes]]
        env = rtw_drive.DrivingVecEnv(num_envs=min(64, 8 * scenes), scenes=subset)
    model = GRPO("RunWalkPolicy", env, policy_kwargs=dict(action_scale="box", log_std_init=-2.0), seed=seed, verbose=0)
    stages = recipes.run_then_walk()  # 3 Run epochs, then 2 Walk epochs
    # the whole recipe in whole updates (a stage ends between updates, so it may need more than 5 x epoch steps)
    full = schedule_timesteps(stages, len(env.query_seeds), model.group_size, model.batch_size)
    timesteps = timesteps or int(os.environ.get("RTW_EXAMPLE_TIMESTEPS", 0)) or full
    schedule = StageScheduleCallback(stages, save_dir=out)
    model.learn(timesteps, callback=schedule)
    print(
        f"trained {model.num_timesteps} timesteps; stages {schedule.transitions}; checkpoints {sorted(schedule.checkpoints)}"
    )
    return model


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="Run-then-Walk GRPO on rtw_drive (the README snippet)")
    parser.add_argument("--scenes", type=int, default=None, help="use the first N train scenes (default: all 4096)")
    parser.add_argument(
        "--timesteps", type=int, default=None, help="GRPO timesteps (default: the whole recipe, 5 epochs in whole updates)"
    )
    parser.add_argument("--out", default="runs/run_then_walk_example", help="checkpoint folder")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.scenes, args.timesteps, args.out, args.seed)
