"""Imitation training: schedules, checkpoints, distributed set-up and the training loop."""
