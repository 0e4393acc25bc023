"""Re-record the legacy models of tests/test_legacy_models.py (run only to replace them on purpose).

``python tests/data/legacy_models/record.py tests/data/legacy_models`` saves one tiny GRPO model per planner head,
trained for a few updates under a StageScheduleCallback with a cosine stage learning-rate schedule, and
``legacy_predictions.npz`` with observations of the training env and the models' deterministic actions on them.
The stored files were made with the code of commit 9d42008 (before the re-layout of issue 14); re-recording them
with newer code makes the test check that newer code instead.
"""

import os
import sys

import numpy as np
import rtw_drive
import torch as th

from sb3_rtw import GRPO, StageScheduleCallback, recipes

HEADS = (
    ("RunWalkPolicy", dict(net_arch=[16])),
    ("TokenPolicy", dict(net_arch=[16], hidden_size=16, embed_dim=8, n_bins=16)),
    ("DiffusionPolicy", dict(net_arch=[16], denoiser_arch=[16])),
)


def main(out: str) -> None:
    th.set_num_threads(1)
    record = {}
    for policy, policy_kwargs in HEADS:
        env = rtw_drive.DrivingVecEnv(num_envs=4, scenes=rtw_drive.make_scenes("train", range(8)))
        model = GRPO(policy, env, group_size=4, batch_size=2, seed=0, device="cpu", policy_kwargs=policy_kwargs)
        stages = recipes.run_then_walk(run_epochs=0.5, walk_epochs=0.5, lr_schedule="cosine", run_learning_rate=1e-4)
        model.learn(64, callback=StageScheduleCallback(stages))
        path = os.path.join(out, f"legacy_{policy}.zip")
        model.save(path)
        obs = env.reset()
        action, _ = model.predict(obs, deterministic=True)
        record[f"{policy}/obs"] = obs
        record[f"{policy}/action"] = action
        print(policy, os.path.getsize(path))
    np.savez_compressed(os.path.join(out, "legacy_predictions.npz"), **record)


if __name__ == "__main__":
    main(sys.argv[1])
