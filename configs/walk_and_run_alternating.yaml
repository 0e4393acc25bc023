# sb3-rtw train --config configs/walk_and_run_alternating.yaml
#
# Walk-and-Run, alternating: Run and Walk stages of one epoch each in turn (Run, Walk, Run, Walk, Run: 3 + 2 epochs,
# interleaved), one KL reference (the SFT policy) and one optimizer throughout (our reading of the paper's
# single-stage training with both rewards; docs/run_then_walk.md).
planner: gaussian            # gaussian | token | diffusion
seed: 0
out: runs/walk_and_run_alternating
threads: 1                   # torch threads: results depend on the reduction order, 1 repeats on any machine
env:
  n_envs: 64                 # DrivingVecEnv sub-envs (all plans of a step are scored in one batched call)
  scenes: 512                # train scenes one stage epoch iterates (the first N seeds of the train split)
sft:                         # behaviour cloning of the human plans (5 % held out; the best held-out epoch is kept)
  scenes: 4096               # the whole train split
  epochs: 30
  batch_size: 256
  learning_rate: 1.0e-3      # decays to 0 over the last 30 % of the steps
# init: runs/demo/sft.zip    # start from a saved checkpoint instead of SFT (its policy becomes the KL reference)
recipe:                      # keyword arguments of sb3_rtw.recipes.walk_and_run_alternating
  name: walk_and_run_alternating
  epochs: 5
  period: 1                  # epochs per stage
  walk_reward: walk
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
