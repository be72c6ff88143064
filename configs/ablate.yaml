# scripts/ablate.py: the ablation table (schema: AblateConfig in the script).
defaults:
  - ablate_schema
  - _self_

experiment: quickstart
suite: MiniHAB-SetTable
steps: 200
batch_size: 32
eval_runs: 1
eval_episodes: 2
eval_workers: 2

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
