# scripts/bench/online.py: collection throughput with MoPA in the loop.
defaults:
  - bench_online_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
