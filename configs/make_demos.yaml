# scripts/make_demos.py: MiniHAB demonstrations in the MS-HAB trajectory format.
defaults:
  - make_demos_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
