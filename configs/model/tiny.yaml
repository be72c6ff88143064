# MoPA policy, tiny preset: a random-init Qwen3-VL built in code (compact Qwen vocabulary) that
# trains on a CPU. Mirrors mopa_rl.models.config.PolicyConfig; the schema (model/mopa_schema) is
# registered by mopa_rl.models.register_configs(), so unknown keys fail at start-up.
# Action split and default cameras come from the embodiment, not from here.
defaults:
  - mopa_schema
  - _self_

embodiment: fetch        # or mopa_dual_arm (docs/robots.md); the demos must be of this robot
cameras: null            # null = the embodiment's cameras (fetch_head, fetch_hand)
image_size: [128, 128]
state_dim: 42             # Fetch's MS-HAB state; null = the demos' (training), e.g. experiment=mopa_dual_arm
chunk_size: 4            # H
n_exec: 2                # actions run per chunk before replanning
num_inference_steps: 4   # Euler steps N
queries_per_bank: 8
variant: mopa            # see variant/*.yaml for the paper's ablations
state_norm: meanstd
action_norm: meanstd
state_norm_min_scale: 0.01   # scale floors: see PolicyConfig
action_norm_min_scale: 0.05

backbone:
  preset: tiny
  pretrained_dir: null
  dtype: float32
  attn_implementation: sdpa
  packed_vision_attention: true   # one SDPA call for all images (same result)
  freeze_vision: false
  freeze_backbone: false
  gradient_checkpointing: false
  resize_to: null
  image_mean: [0.5, 0.5, 0.5]
  image_std: [0.5, 0.5, 0.5]
  vocab_max_rank: 1024
  hidden_size: 64
  num_layers: 2
  num_heads: 4
  num_kv_heads: 2
  head_dim: 16
  intermediate_size: 128
  mrope_section: [4, 2, 2]   # sums to head_dim / 2
  rope_theta: 5000000.0
  vision_depth: 2
  vision_hidden_size: 32
  vision_num_heads: 2
  vision_intermediate_size: 64
  vision_position_grid: 8
  deepstack_indexes: [0]     # each < vision_depth
  patch_size: 16
  spatial_merge_size: 2
  temporal_patch_size: 2

decoder:
  width: 64
  depth: 2
  num_heads: 4
  mlp_ratio: 4.0
  skip_final_query_update: true
  state_encoder: linear     # E_s^k: linear | mlp (two layers, 4 x width hidden)
