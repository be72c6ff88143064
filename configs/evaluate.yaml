# scripts/evaluate.py: the paper's evaluation protocol (schema: EvaluateConfig in the script).
defaults:
  - evaluate_schema
  - _self_

suite: MiniHAB-SetTable
split: val
runs: 3
episodes: 100
workers: 2
max_steps: 200

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
