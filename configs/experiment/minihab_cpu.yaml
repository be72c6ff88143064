# @package _global_
# The CPU recipe for MiniHAB SetTable (docs/results.md has what it reaches and what it costs):
# the tiny MoPA with a two-layer state encoder, trained long at a high learning rate (the
# state-only screen showed the 6000-step, 3e-4 recipe was under-trained), skill-balanced batches
# (one policy for the suite, each skill weighted alike), random-shift augmentation and EMA.
defaults:
  - override /model: tiny

suite: MiniHAB-SetTable
model:
  decoder:
    state_encoder: mlp
data:
  batch_size: 64
  prefetch: 1
  sampling: skill_balanced
train:
  steps: 40000
  checkpoint_every: 2000
  keep_last: 3
  log_every: 100
  device: cpu
  image_shift: 4
optim:
  lr: 1.0e-3
  warmup_steps: 500
  min_lr_ratio: 0.05
  ema_decay: 0.999
