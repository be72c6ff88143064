# Demo replay buffer: mirrors mopa_rl.data.config.DemoBufferConfig (field docs there), which
# mopa_rl.data.config.register_configs() registers as data/demo_schema so that a typo fails at start-up.
defaults:
  - demo_schema
  - _self_

paths: ???
horizon: 4
cache_dir: null
batch_size: 64
cameras: null
sampling: uniform
seed: 0
prefetch: 0
append_dir: null
append_shard_rows: 50000
appended_fraction: 0.0
embodiment: fetch
state_layout: auto
held_tolerance: 0.0001
stats_reservoir: 131072
rebuild: false
num_workers: 0
progress: true
lerobot_mapping: {}
lerobot_backend: pyarrow
