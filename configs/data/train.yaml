# Demo buffer for training: the demo buffer schema plus `dir` (a folder of .h5 demo files).
defaults:
  - train_data_schema
  - _self_

dir: null
paths: []
horizon: 4
batch_size: 64
sampling: uniform
seed: 0
prefetch: 1          # sample the next batch in a background thread (order stays exact)
