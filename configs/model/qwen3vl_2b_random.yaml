# Qwen3-VL-2B architecture built in code with random init (GPU benchmarks without weights).
# bf16 weights for GPU training; the tiny-architecture fields of BackboneConfig are unused.
defaults:
  - mopa_schema
  - _self_

embodiment: fetch
cameras: null
image_size: [128, 128]
state_dim: 42
chunk_size: 4
n_exec: 2
num_inference_steps: 4
queries_per_bank: 8
variant: mopa
state_norm: meanstd
action_norm: meanstd
state_norm_min_scale: 0.01   # scale floors: see PolicyConfig
action_norm_min_scale: 0.05

backbone:
  preset: qwen3vl-2b-random
  pretrained_dir: null
  dtype: bfloat16
  attn_implementation: sdpa
  packed_vision_attention: true   # one SDPA call for all images (same result)
  freeze_vision: false
  freeze_backbone: false
  gradient_checkpointing: false
  resize_to: 256           # as the released preprocessor does for 128 px images (64 tokens)
  image_mean: [0.5, 0.5, 0.5]
  image_std: [0.5, 0.5, 0.5]

decoder:                   # our choice (the paper gives no sizes): ~300M parameters
  width: 768
  depth: 8
  num_heads: 12
  mlp_ratio: 4.0
  skip_final_query_update: true
  state_encoder: linear     # E_s^k: linear | mlp (two layers, 4 x width hidden)
