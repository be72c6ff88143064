defaults:
  - pick_cube_fetch
  - _self_

obs_mode: state
