# sb3-rtw train --config configs/only_run.yaml
#
# The Run-only ablation: PDMS-reward GRPO from SFT for the same 5-epoch budget as Run-then-Walk (3 + 2).
planner: gaussian            # gaussian | token | diffusion
seed: 0
out: runs/only_run
threads: 1                   # torch threads: results depend on the reduction order, 1 repeats on any machine
env:
  n_envs: 64                 # DrivingVecEnv sub-envs (all plans of a step are scored in one batched call)
  scenes: 512                # train scenes one stage epoch iterates (the first N seeds of the train split)
sft:                         # behaviour cloning of the human plans (5 % held out; the best held-out epoch is kept)
  scenes: 4096               # the whole train split
  epochs: 30
  batch_size: 256
  learning_rate: 1.0e-3      # decays to 0 over the last 30 % of the steps
# init: runs/demo/sft.zip    # instead of the sft section (remove it): a fresh schedule from this GRPO zip's policy
#                            # weights, which are the first stage's KL reference; its planner must be `planner` and
#                            # policy_kwargs must fit its network; `sb3-rtw train --resume DIR` continues a run
recipe:                      # keyword arguments of sb3_rtw.recipes.only_run
  name: only_run
  epochs: 5
grpo:                        # the paper's release (sb3_rtw.recipes.release_grpo_kwargs)
  group_size: 8              # samples per query
  batch_size: 128            # queries per rollout (1,024 plans)
  minibatch_size: 256        # plans per optimizer step: 32 queries, 4 steps per rollout
  n_epochs: 1                # one pass over each rollout
  learning_rate: 1.0e-6      # the release's (constant)
  beta: 1.0e-3               # KL weight (k3 estimator, EasyR1's low_var_kl)
  clip_range: 0.2
  clip_range_high: 0.3
  loss_type: bnpo            # token-mean
  max_grad_norm: 1.0
policy_kwargs:
  net_arch: [256, 256]
  action_scale: box
  log_std_init: -2.0
  optimizer_class: adamw     # AdamW, betas 0.9 / 0.999, weight decay 1e-2 (the release's)
  optimizer_kwargs:
    weight_decay: 1.0e-2
eval:                        # the NAVSIM-format table at the end (omit to skip)
  suite: navtest
  n_scenes: 1024
