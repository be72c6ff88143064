# @package _global_
# One minihab_cpu policy per skill group (the Pick pair, the Place pair, the drawer pair, and
# OpenFridge alone): the same recipe, 8000 steps x 64 each (256k samples per skill of a pair, 512k
# for OpenFridge); evaluate the four together with `evaluate.py 'checkpoints={...}'`. What they
# reach and cost on 2 cores: docs/results.md. Pass suite= and the group's data.paths.
defaults:
  - minihab_cpu

train:
  steps: 8000
  checkpoint_every: 1000
