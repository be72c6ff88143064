# scripts/bench/env.py: env throughput (see the script's docstring).
defaults:
  - bench_env_schema
  - env: pick_cube_fetch
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
