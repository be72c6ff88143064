# scripts/bench/rl.py: RL throughput (env steps/s, PPO updates/s, time shares).
defaults:
  - bench_rl_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
