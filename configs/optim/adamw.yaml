# AdamW + linear warmup + cosine decay (schema: mopa_rl.train.config.OptimConfig).
defaults:
  - optim_schema
  - _self_

lr: 1.0e-4
backbone_lr: null
weight_decay: 0.01
betas: [0.9, 0.95]
eps: 1.0e-8
warmup_steps: 1000
min_lr_ratio: 0.05
grad_clip: 1.0
implementation: auto   # AdamW kernel: auto | fused | foreach | for_loop
ema_decay: null
ema_warmup: true   # decay min(ema_decay, (1 + n) / (10 + n)) after n updates
