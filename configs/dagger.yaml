# scripts/dagger.py: DAgger / self-imitation from an imitation checkpoint (schema: DaggerConfig).
defaults:
  - dagger_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
