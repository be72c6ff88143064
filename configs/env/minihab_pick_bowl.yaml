# MiniHAB PickBowl (download-free household skill, see envs/minihab): Fetch, MS-HAB's 42-D state.
defaults:
  - schema
  - _self_

env_id: MiniHAB-PickBowl-v0
obs_mode: rgb
