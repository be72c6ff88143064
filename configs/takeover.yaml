# scripts/takeover.py: can the demonstrator finish from the learner's states? (schema: TakeoverConfig)
defaults:
  - takeover_schema
  - _self_

suite: MiniHAB-SetTable
split: val
episodes: 20
every: 20
workers: 2
max_steps: 200

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
