# sb3-rtw train --config configs/recogdrive.yaml
#
# The paper's ReCogDrive setting: the diffusion planner, Run for 5 epochs at learning rate 1e-4, then Walk for 1
# epoch at 1e-6, each with a cosine decay over its stage; Walk re-anchored to the Run checkpoint with a fresh
# optimizer. The rest as the AutoDrive-P3 release trains (docs/run_then_walk.md lists what differs).
planner: diffusion
seed: 0
out: runs/recogdrive
threads: 1
env:
  n_envs: 64
  scenes: 512
sft:
  scenes: 4096
  epochs: 30
  batch_size: 256
  learning_rate: 1.0e-3
recipe:                      # keyword arguments of sb3_rtw.recipes.run_then_walk
  name: run_then_walk
  run_epochs: 5
  walk_epochs: 1
  run_learning_rate: 1.0e-4
  walk_learning_rate: 1.0e-6
  lr_schedule: cosine        # within each stage, from its learning rate down to 0
  reanchor: true
  reset_optimizer: true
grpo:
  group_size: 8
  batch_size: 128
  minibatch_size: 256
  n_epochs: 1
  learning_rate: 1.0e-4      # the stages set their own; this is the model's before the schedule starts
  beta: 1.0e-3
  clip_range: 0.2
  clip_range_high: 0.3
  loss_type: bnpo
  max_grad_norm: 1.0
policy_kwargs:
  net_arch: [256, 256]
  optimizer_class: adamw
  optimizer_kwargs:
    weight_decay: 1.0e-2
eval:
  suite: navtest
  n_scenes: 1024
