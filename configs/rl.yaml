# scripts/rl.py: PPO fine-tuning of a flow policy from an imitation checkpoint (schema: RLConfig).
defaults:
  - rl_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
