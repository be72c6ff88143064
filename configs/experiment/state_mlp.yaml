# @package _global_
# The state-only baseline (model=state_mlp) on CPU: minutes per skill. Same demos, seeds and
# evaluation as MoPA; it reads the 42-D state only (the demo buffer stores no images for it).
defaults:
  - override /model: state_mlp

suite: MiniHAB-SetTable
data:
  batch_size: 256
  prefetch: 1
train:
  steps: 6000
  checkpoint_every: 2000
  log_every: 100
  device: cpu
optim:
  lr: 3.0e-4
  warmup_steps: 200
  min_lr_ratio: 0.05
  ema_decay: 0.999
