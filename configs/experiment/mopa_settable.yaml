# @package _global_
# The paper's SetTable setting: Qwen3-VL-2B MoPA, batch 64, 100k AdamW steps with cosine decay,
# H = 4, 8 queries per bank, 4 Euler steps, execute 2 actions then replan.
#   python scripts/train.py experiment=mopa_settable data.dir=DEMOS \
#     model.backbone.pretrained_dir=/path/to/Qwen3-VL-2B-Instruct out=RUN
defaults:
  - override /model: qwen3vl_2b

suite: MiniHAB-SetTable
data:
  batch_size: 64
  horizon: 4
train:
  steps: 100000
  checkpoint_every: 5000
  amp: auto
optim:
  lr: 1.0e-4
  backbone_lr: 2.0e-5
  warmup_steps: 1000
  ema_decay: 0.999
eval:
  every: 10000
  episodes: 20
  workers: 4
