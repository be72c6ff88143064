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
    "DEMONSTRATOR_CHUNK_KEY",
    "DEMONSTRATOR_CHUNK_STEPS_KEY",
    "DEPTH_KEY",
    "DONE_KEY",
    "EPISODE_SEED_KEY",
    "FAIL_KEY",
    "IMAGE_KEY",
    "INFO_KEY",
    "INSTRUCTION_KEY",
    "LABEL_CHUNK_IS_PAD_KEY",
    "LABEL_CHUNK_KEY",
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

#: DAgger's chunk-consistent labels, written next to the simulator
#: (:class:`mopa_rl.envs.minihab.demonstrator_label.DemonstratorLabel` with ``horizon=H``): the
#: demonstrator's next ``H`` actions from the visited state ``float32 (B, H, A)`` (the last one
#: repeated after its episode would have ended) and how many it played ``int64 (B,)``.
DEMONSTRATOR_CHUNK_KEY: NestedKey = "demonstrator_chunk"
DEMONSTRATOR_CHUNK_STEPS_KEY: NestedKey = "demonstrator_chunk_steps"
#: Stored with appended buffer rows: the training chunk of the row ``float32 (T, H, A)`` and its
#: padding ``bool (T, H)``. The row's own ``action`` chunk is built from the rows that follow;
#: these replace it where the label came as a whole chunk (:mod:`mopa_rl.data.transforms`).
LABEL_CHUNK_KEY: NestedKey = ("label", "chunk")
LABEL_CHUNK_IS_PAD_KEY: NestedKey = ("label", "chunk_is_pad")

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
