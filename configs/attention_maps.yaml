# scripts/attention_maps.py: query attention over the camera images (schema: AttentionMapsConfig).
defaults:
  - attention_maps_schema
  - _self_

source: demos
frames: 4

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
