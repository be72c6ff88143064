"""Tensordict keys used across mopa-rl, reusing TorchRL's VLA schema names.

Observation keys follow :mod:`torchrl.data.vla.schema`; the few keys the schema does not define
(depth, success/fail flags, per-check info, episode seeds) are added here so that every module
agrees on one spelling.
"""

from __future__ import annotations

from tensordict.utils import NestedKey
from torchrl.data.vla.schema import (
    ACTION_CHUNK_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    IMAGE_KEY,
    INSTRUCTION_KEY,
    OBSERVATION_KEY,
    STATE_KEY,
    VLA_ACTION_KEY,
)

__all__ = [
    "ACTION_CHUNK_KEY",
    "ACTION_IS_PAD_KEY",
    "ACTION_KEY",
    "DEPTH_KEY",
    "DONE_KEY",
    "EPISODE_SEED_KEY",
    "FAIL_KEY",
    "IMAGE_KEY",
    "INFO_KEY",
    "INSTRUCTION_KEY",
    "OBSERVATION_KEY",
    "OBSERVE_NEXT_KEY",
    "REWARD_KEY",
    "STATE_KEY",
    "SUCCESS_KEY",
    "TERMINATED_KEY",
    "TRUNCATED_KEY",
    "VLA_ACTION_KEY",
    "depth_key",
    "image_key",
]

#: Depth images ``int16 (B, 1, H, W)`` in millimetres, keyed by camera name below this root.
DEPTH_KEY: NestedKey = (OBSERVATION_KEY, "depth")
#: Task success / failure flags ``bool (B, 1)`` (ManiSkill's ``info["success"]`` / ``info["fail"]``).
SUCCESS_KEY: NestedKey = "success"
FAIL_KEY: NestedKey = "fail"
#: Every other per-step check the task reports in ``info`` (e.g. ``is_grasped``), ``(B, 1)``.
INFO_KEY: NestedKey = "info"
#: The seed of the current episode ``int64 (B,)``: resetting with it replays the episode.
EPISODE_SEED_KEY: NestedKey = "episode_seed"

#: ``bool (B, 1)``, set by whoever acts: whether the observation the next env step returns will be
#: read. ``False`` lets an env made with ``render_on_demand=True`` skip rendering its cameras for
#: that step (the chunk executor knows: it reads the observation only when it replans).
OBSERVE_NEXT_KEY: NestedKey = "observe_next"

REWARD_KEY: NestedKey = "reward"
DONE_KEY: NestedKey = "done"
TERMINATED_KEY: NestedKey = "terminated"
TRUNCATED_KEY: NestedKey = "truncated"


def image_key(camera: str) -> tuple[str, str, str]:
    """``("observation", "image", camera)``: uint8 ``(B, 3, H, W)``."""
    return (*IMAGE_KEY, camera)


def depth_key(camera: str) -> tuple[str, str, str]:
    """``("observation", "depth", camera)``: int16 ``(B, 1, H, W)``."""
    return (*DEPTH_KEY, camera)
