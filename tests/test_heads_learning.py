"""Token and diffusion planners end to end on rtw_drive: SFT on human plans, then a short GRPO run.

For each head: SFT (``sb3_rtw.sft.behaviour_cloning``, i.e. ``policy.sft_loss``) on 512 train scenes must lower
the L2 error to the human plan on held-out navtest scenes, and a short GRPO run (PDMS reward, on 128 other
train scenes) must raise the deterministic navtest PDMS above the SFT checkpoint's. Everything is seeded
(torch runs single-threaded, see conftest.py), so the run is deterministic.
"""

import numpy as np
import pytest
import rtw_drive

from sb3_rtw.grpo import GRPO
from sb3_rtw.policies import DiffusionTrajectoryPolicy, TokenTrajectoryPolicy
from sb3_rtw.sft import behaviour_cloning, collect_demonstrations

N_SFT, N_RL, N_EVAL = 512, 128, 128

#: per head: policy alias and kwargs, GRPO learning rate and number of updates (group 8 x batch 16 each)
HEADS = {
    "token": ("TokenPolicy", dict(net_arch=[256, 256]), 3e-5, 3),
    "diffusion": ("DiffusionPolicy", dict(net_arch=[256, 256]), 3e-5, 4),
}


@pytest.fixture(scope="module")
def data():
    train_seeds = np.asarray(rtw_drive.suite_seeds("train"))
    navtest_seeds = np.asarray(rtw_drive.suite_seeds("navtest"))[:N_EVAL]
    obs, plans = collect_demonstrations(rtw_drive.DrivingEnv(suite="train"), train_seeds[:N_SFT])
    eval_env = rtw_drive.DrivingEnv(suite="navtest")
    eval_obs, eval_plans = collect_demonstrations(eval_env, navtest_seeds)
    eval_scenes = [eval_env.get_scene(int(s)) for s in navtest_seeds]
    train_env = rtw_drive.DrivingEnv(suite="train")
    rl_scenes = [train_env.get_scene(int(s)) for s in train_seeds[2048 : 2048 + N_RL]]  # disjoint from the SFT scenes
    return dict(obs=obs, plans=plans, eval_obs=eval_obs, eval_plans=eval_plans, eval_scenes=eval_scenes, rl_scenes=rl_scenes)


def navtest_pdms(model: GRPO, data: dict) -> float:
    plans, _ = model.predict(data["eval_obs"], deterministic=True)
    scores = rtw_drive.score(data["eval_scenes"], np.asarray(plans, dtype=np.float64)[:, None], on_invalid="zero")
    return 100.0 * float(np.mean(scores["pdms"]))


def l2_to_human(model: GRPO, data: dict) -> float:
    plans, _ = model.predict(data["eval_obs"], deterministic=True)
    return float(np.linalg.norm(plans[..., :2] - data["eval_plans"][..., :2], axis=-1).mean())


@pytest.mark.slow
@pytest.mark.parametrize("head", list(HEADS))
def test_sft_then_grpo_raises_navtest_pdms(head, data):
    alias, policy_kwargs, learning_rate, updates = HEADS[head]
    env = rtw_drive.DrivingVecEnv(32, scenes=data["rl_scenes"])
    model = GRPO(
        alias, env, group_size=8, batch_size=16, learning_rate=learning_rate, beta=0.0, policy_kwargs=policy_kwargs, seed=0
    )
    assert isinstance(model.policy, (TokenTrajectoryPolicy, DiffusionTrajectoryPolicy))

    l2_before = l2_to_human(model, data)
    behaviour_cloning(
        model,
        data["obs"],
        data["plans"],
        epochs=10,
        batch_size=128,
        learning_rate=1e-3,
        progress_bar=False,
        seed=0,
        lr_schedule="constant",
    )
    l2_sft = l2_to_human(model, data)
    assert l2_sft < 0.5 * l2_before, (l2_before, l2_sft)
    pdms_sft = navtest_pdms(model, data)

    model.learn(updates * 8 * 16)
    assert model.num_timesteps == updates * 8 * 16
    pdms_grpo = navtest_pdms(model, data)
    print(f"{head}: L2 {l2_before:.2f} -> {l2_sft:.2f} m after SFT; navtest PDMS SFT {pdms_sft:.2f} -> GRPO {pdms_grpo:.2f}")
    assert pdms_grpo > pdms_sft, (pdms_sft, pdms_grpo)
