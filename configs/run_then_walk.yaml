# sb3-rtw train --config configs/run_then_walk.yaml
#
# Run-then-Walk, the paper's AutoDrive-P3 setting (3 Run epochs, then 2 Walk epochs), trained as its release trains
# (docs/run_then_walk.md lists what still differs), from a fresh SFT checkpoint.
planner: gaussian            # gaussian | token | diffusion
seed: 0
out: runs/run_then_walk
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
recipe:                      # keyword arguments of sb3_rtw.recipes.run_then_walk
  name: run_then_walk
  run_epochs: 3
  walk_epochs: 2
  walk_reward: walk          # the paper's NC + DAC (walk_released: the release's TTC gate)
  reanchor: true             # Walk's KL reference: the Run checkpoint
  reset_optimizer: true      # Walk starts with a fresh optimizer, as the release restarts from the merged Run model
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
