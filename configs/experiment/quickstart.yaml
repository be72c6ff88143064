# @package _global_
# The embedded default (`make quickstart`): tiny MoPA on CPU, minutes not hours. The recipe of
# experiment=minihab_cpu (two-layer state encoder, lr 1e-3, EMA with warmup, random shift) at
# batch 32 and a short budget; docs/results.md has what it reaches.
defaults:
  - override /model: tiny

suite: MiniHAB-SetTable
model:
  decoder:
    state_encoder: mlp
data:
  batch_size: 32
  prefetch: 1
  sampling: skill_balanced
train:
  steps: 4000
  checkpoint_every: 1000
  keep_last: 2
  log_every: 25
  device: cpu
  image_shift: 4
optim:
  lr: 1.0e-3
  warmup_steps: 200
  min_lr_ratio: 0.05
  ema_decay: 0.999
