# ManiSkill's built-in PickCube-v1 with Fetch: needs no downloaded assets.
defaults:
  - schema
  - _self_

env_id: PickCube-v1
obs_mode: rgb
