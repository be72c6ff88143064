# Baseline: flow matching on the 42-D proprioceptive state alone (no images, no language), an MLP
# vector field (mopa_rl.models.state_mlp). Trained, sampled and executed like MoPA, so its row in a
# table bounds what the state gives. The demo buffer stores no images for it (fast to train).
defaults:
  - mopa_schema
  - _self_

architecture: state_mlp
embodiment: fetch
state_dim: 42
chunk_size: 4            # H
n_exec: 2                # actions run per chunk before replanning
num_inference_steps: 4   # Euler steps N
state_norm: meanstd
action_norm: meanstd
state_norm_min_scale: 0.01
action_norm_min_scale: 0.05
mlp:
  width: 512
  depth: 3
  time_dim: 64
