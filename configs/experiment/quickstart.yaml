# @package _global_
# The embedded default: tiny MoPA on CPU, minutes not hours.
defaults:
  - override /model: tiny

suite: MiniHAB-SetTable
data:
  batch_size: 32
  prefetch: 1
train:
  steps: 1500
  checkpoint_every: 500
  log_every: 25
  device: cpu
optim:
  lr: 3.0e-4
  warmup_steps: 100
  min_lr_ratio: 0.1
