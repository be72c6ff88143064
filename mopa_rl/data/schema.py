"""Layout of the demonstration data: the 42-D state, the stored rows, the extra key names.

One stored row is one step ``t`` of an episode with ``T`` actions: the observation at ``t``
(frames ``0..T-1``; the final observation ``T`` has no action and is not stored), the action taken
at ``t`` and the flags the env reported after it. Keys reuse :mod:`mopa_rl.keys` (TorchRL's VLA
schema); the bookkeeping keys below exist only in demo buffers.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey

from mopa_rl.keys import (
    ACTION_KEY,
    DONE_KEY,
    FAIL_KEY,
    STATE_KEY,
    SUCCESS_KEY,
    TERMINATED_KEY,
    TRUNCATED_KEY,
    image_key,
)

__all__ = [
    "EPISODE_ID_KEY",
    "FLAG_KEYS",
    "INSTRUCTION_ID_KEY",
    "SKILL_ID_KEY",
    "STATE_DIM",
    "STATE_FIELDS",
    "STEP_INDEX_KEY",
    "StateBlock",
    "StateField",
    "StateLayout",
    "mshab_state_layout",
    "row_template",
]

#: Global episode index in the buffer ``int64 (B,)``: ``buffer.meta.episodes`` maps it to its source.
EPISODE_ID_KEY: NestedKey = "episode_id"
#: Step ``t`` of the row inside its episode ``int64 (B,)``.
STEP_INDEX_KEY: NestedKey = "step_index"
#: Index into ``buffer.meta.skills`` ``int64 (B,)``.
SKILL_ID_KEY: NestedKey = "skill_id"
#: Index into ``buffer.meta.instructions`` ``int64 (B,)`` (strings cannot be memory-mapped).
INSTRUCTION_ID_KEY: NestedKey = "instruction_id"
#: Per-step flags, ``bool (B, 1)``. ``done`` is ``terminated | truncated``, and also True on the
#: last stored step of every episode: the recorded trajectory ends there whatever the env said.
FLAG_KEYS: tuple[NestedKey, ...] = (TERMINATED_KEY, TRUNCATED_KEY, DONE_KEY, SUCCESS_KEY, FAIL_KEY)


@dataclass(frozen=True)
class StateField:
    """One block of the state vector: the h5 dataset under ``obs/`` and its width."""

    group: str
    name: str
    dim: int

    @property
    def key(self) -> str:
        return f"obs/{self.group}/{self.name}"


#: The 42-D state, in order (docs/formats.md section 1): qpos 12 + qvel 12 (virtual base joints
#: removed) + tcp pose 7 + object pose 7 + goal position 3 + is_grasped 1.
STATE_FIELDS: tuple[StateField, ...] = (
    StateField("agent", "qpos", 12),
    StateField("agent", "qvel", 12),
    StateField("extra", "tcp_pose_wrt_base", 7),
    StateField("extra", "obj_pose_wrt_base", 7),
    StateField("extra", "goal_pos_wrt_base", 3),
    StateField("extra", "is_grasped", 1),
)
STATE_DIM: int = sum(f.dim for f in STATE_FIELDS)


@dataclass(frozen=True)
class StateBlock:
    """One block of a file's state vector.

    Attributes:
        key: the dataset inside a ``traj_<i>`` group (``"obs/agent/qpos"``; ``"obs"`` for a flat
            ``obs_mode="state"`` file); frames of more than one dimension are flattened.
        dim: the columns it contributes.
        virtual: leading columns a file may hold in addition (a mobile base's virtual joints,
            listed first by ManiSkill); dropped when present.
    """

    key: str
    dim: int
    virtual: int = 0

    @property
    def stored_widths(self) -> tuple[int, ...]:
        """Per-frame widths accepted in a file."""
        return (self.dim,) if self.virtual == 0 else (self.dim, self.dim + self.virtual)


@dataclass(frozen=True)
class StateLayout:
    """Which datasets make the state ``(T + 1, dim)``, in order (docs/formats.md section 4).

    ``name``: ``"mshab"`` (the 42-D layout), ``"flat"`` (ManiSkill's flattened ``obs``) or
    ``"generic"`` (every ``obs/agent`` then ``obs/extra`` leaf of a dict observation).
    """

    name: str
    blocks: tuple[StateBlock, ...]

    @property
    def dim(self) -> int:
        return sum(b.dim for b in self.blocks)

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "blocks": [[b.key, b.dim, b.virtual] for b in self.blocks]}

    @classmethod
    def from_dict(cls, data: dict) -> StateLayout:
        return cls(data["name"], tuple(StateBlock(k, int(d), int(v)) for k, d, v in data["blocks"]))


def mshab_state_layout(num_virtual_joints: int) -> StateLayout:
    """MS-HAB's 42-D layout; ``agent/qpos``/``qvel`` may also hold the base's virtual joints."""
    blocks = (
        StateBlock(f.key, f.dim, num_virtual_joints if f.group == "agent" else 0)
        for f in STATE_FIELDS
    )
    return StateLayout("mshab", tuple(blocks))


def row_template(
    cameras: tuple[str, ...], image_hw: tuple[int, int] | None, state_dim: int, action_dim: int
) -> TensorDict:
    """A single zero row ``batch_size=[]`` with every stored key, dtype and shape (no image keys
    when ``cameras`` is empty)."""
    data: dict[NestedKey, torch.Tensor] = {}
    if cameras:
        if image_hw is None:
            raise ValueError(f"cameras {list(cameras)} need an image size, got image_hw=None")
        h, w = image_hw
        data = {image_key(cam): torch.zeros(3, h, w, dtype=torch.uint8) for cam in cameras}
    data[STATE_KEY] = torch.zeros(state_dim, dtype=torch.float32)
    data[ACTION_KEY] = torch.zeros(action_dim, dtype=torch.float32)
    for key in (EPISODE_ID_KEY, STEP_INDEX_KEY, SKILL_ID_KEY, INSTRUCTION_ID_KEY):
        data[key] = torch.zeros((), dtype=torch.int64)
    for key in FLAG_KEYS:
        data[key] = torch.zeros(1, dtype=torch.bool)
    td = TensorDict(batch_size=[])
    for key, value in data.items():
        td.set(key, value)
    return td
