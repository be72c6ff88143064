# scripts/bench/serving.py: one served policy copy against a copy per worker.
defaults:
  - bench_serving_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
