# scripts/train.py: imitation training (schema: mopa_rl.train.config.TrainConfig).
defaults:
  - train_schema
  - model: tiny
  - data: train
  - optim: adamw
  - _self_
  - experiment: null

out: ???
model:
  state_dim: null   # the demos' state size (an explicit model.state_dim=N is checked against them)
resume: false
suite: MiniHAB-SetTable

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
