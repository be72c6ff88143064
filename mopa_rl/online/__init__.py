"""Closing the loop online: parallel rollout collection with TorchRL collectors, DAgger, and
fine-tuning on the policy's own successful rollouts."""
