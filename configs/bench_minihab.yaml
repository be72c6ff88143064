# scripts/bench/minihab.py: MiniHAB demonstrator success and demo throughput.
defaults:
  - bench_minihab_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
