# scripts/bench/render.py: camera rendering cost with the original and decimated robot meshes.
defaults:
  - bench_render_schema
  - _self_

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
