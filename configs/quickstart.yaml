# scripts/quickstart.py: demos -> tiny MoPA training -> evaluation (what `make quickstart` runs).
defaults:
  - quickstart_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
