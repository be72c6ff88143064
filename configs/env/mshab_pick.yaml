# MS-HAB Pick (needs the mshab package and its assets; make_env says what is missing).
defaults:
  - schema
  - _self_

env_id: PickSubtaskTrain-v0
obs_mode: rgb
max_episode_steps: 200
mshab:
  task: set_table
  split: train
  target: all
