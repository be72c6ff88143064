# @package _global_
# The paper's real dual-arm mobile robot (embodiment mopa_dual_arm: 17-D actions, 18-D state,
# cameras head / left_wrist / right_wrist; docs/robots.md) trained on its recording in LeRobot
# format: data.dir=LEROBOT_DIR. Tiny backbone; the paper's real-world recipe is H = 4, batch 64,
# 50k steps, one policy for all tasks. The robot has no simulator: nothing is evaluated while
# training (serve the checkpoint: scripts/serve.py, docs/serving.md).
defaults:
  - override /model: tiny

model:
  embodiment: mopa_dual_arm
  state_dim: null          # the recording's (18 for the documented layout)
  chunk_size: 4
data:
  batch_size: 64
  prefetch: 1
train:
  steps: 50000
  checkpoint_every: 5000
eval:
  every: 0
