# scripts/bench/train.py: training throughput and data-wait share (tiny preset, CPU).
defaults:
  - bench_train_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
