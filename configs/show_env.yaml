# scripts/show_env.py: a short rollout, saved as a camera strip and video.
defaults:
  - show_env_schema
  - env: pick_cube_fetch
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
