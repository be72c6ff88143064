"""From ManiSkill's nested observation dicts to mopa-rl's tensordict entries.

The proprioceptive state follows MS-HAB's 42-D layout whenever the task exposes MS-HAB's extra
fields: ``agent/qpos`` 12 + ``agent/qvel`` 12 (Fetch's virtual base joints removed) +
``extra/tcp_pose_wrt_base`` 7 + ``extra/obj_pose_wrt_base`` 7 + ``extra/goal_pos_wrt_base`` 3 +
``extra/is_grasped`` 1. Other tasks get every agent and extra entry flattened in the task's own
order; either way the :class:`StateLayout` records which slice holds what.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import torch

from mopa_rl.embodiment import Embodiment

__all__ = ["MSHAB_EXTRA_FIELDS", "StateComposer", "StateField", "StateLayout", "camera_frames"]

#: The ``extra`` entries of MS-HAB's state, in order, with their sizes.
MSHAB_EXTRA_FIELDS: tuple[tuple[str, int], ...] = (
    ("tcp_pose_wrt_base", 7),
    ("obj_pose_wrt_base", 7),
    ("goal_pos_wrt_base", 3),
    ("is_grasped", 1),
)


@dataclass(frozen=True)
class StateField:
    """``state[..., start:stop]`` holds observation entry ``name`` (e.g. ``"agent/qpos"``)."""

    name: str
    start: int
    stop: int


@dataclass(frozen=True)
class StateLayout:
    """Which slice of ``("observation", "state")`` holds which observation entry."""

    kind: Literal["mshab", "flat"]
    fields: tuple[StateField, ...]

    @property
    def dim(self) -> int:
        return self.fields[-1].stop if self.fields else 0

    def slice(self, name: str) -> slice:
        for f in self.fields:
            if f.name == name:
                return slice(f.start, f.stop)
        raise KeyError(f"state has no field {name!r}; fields: {[f.name for f in self.fields]}")

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "fields": [[f.name, f.start, f.stop] for f in self.fields]}


def _leaf_dim(space_shape: Sequence[int]) -> int:
    # Batched ManiSkill spaces are (B, *feature); a per-env scalar (B,) becomes one column.
    feature = tuple(space_shape[1:])
    n = 1
    for s in feature:
        n *= int(s)
    return n


class StateComposer:
    """Builds the flat state ``(B, D)`` float32 from a ManiSkill observation dict.

    Args:
        observation_shapes: ``{"agent": {"qpos": (B, 15), ...}, "extra": {...}}``, batched shapes
            of the task's state entries (sensor entries are ignored).
        joint_names: the robot's active joint names, in ``qpos`` order.
        embodiment: gives the virtual joints to drop from ``qpos``/``qvel``.
    """

    def __init__(
        self,
        observation_shapes: Mapping[str, Mapping[str, Sequence[int]]],
        joint_names: Sequence[str],
        embodiment: Embodiment,
    ) -> None:
        agent = dict(observation_shapes.get("agent", {}))
        extra = dict(observation_shapes.get("extra", {}))
        drop = set(embodiment.virtual_joints)
        self._joint_keep: torch.Tensor | None = None
        n_joints = len(joint_names)
        if drop & set(joint_names):
            keep = [i for i, n in enumerate(joint_names) if n not in drop]
            self._joint_keep = torch.tensor(keep, dtype=torch.long)
        self._n_joints = n_joints
        self._plan: tuple[tuple[str, str, torch.Tensor | None], ...] | None = None
        is_mshab = all(name in extra for name, _ in MSHAB_EXTRA_FIELDS) and {"qpos", "qvel"} <= set(
            agent
        )
        entries: list[tuple[str, str]] = []
        if is_mshab:
            entries = [("agent", "qpos"), ("agent", "qvel")]
            entries += [("extra", name) for name, _ in MSHAB_EXTRA_FIELDS]
        else:
            entries = [("agent", k) for k in agent] + [("extra", k) for k in extra]
        shapes = {"agent": agent, "extra": extra}
        fields, start = [], 0
        for group, key in entries:
            dim = _leaf_dim(shapes[group][key])
            if (
                group == "agent"
                and key in ("qpos", "qvel")
                and dim == n_joints
                and self._joint_keep is not None
            ):
                dim = len(self._joint_keep)
            fields.append(StateField(f"{group}/{key}", start, start + dim))
            start += dim
        self.entries = tuple(entries)
        self.layout = StateLayout("mshab" if is_mshab else "flat", tuple(fields))
        if is_mshab and self.layout.dim != 42:
            raise ValueError(
                f"task exposes MS-HAB's state fields but they add up to {self.layout.dim} values, "
                f"not 42: {self.layout.to_dict()}"
            )

    def __call__(self, obs: Mapping[str, Mapping[str, torch.Tensor]]) -> torch.Tensor:
        """Flat state ``(B, D)`` float32 from ``obs`` (ManiSkill's nested dict)."""
        # Runs on every env step: which entries drop virtual joints is decided once, in _plan.
        plan = self._plan if self._plan is not None else self._make_plan(obs)
        parts = []
        for group, key, keep in plan:
            x = obs[group][key]
            if x.ndim != 2:
                x = x.unsqueeze(-1) if x.ndim == 1 else x.flatten(1)
            if keep is not None:
                x = x.index_select(-1, keep)
            parts.append(x if x.dtype == torch.float32 else x.float())
        return torch.cat(parts, dim=-1)

    def _make_plan(
        self, obs: Mapping[str, Mapping[str, torch.Tensor]]
    ) -> tuple[tuple[str, str, torch.Tensor | None], ...]:
        """``(group, key, joint index or None)`` per entry, on the device of ``obs``."""
        plan = []
        for group, key in self.entries:
            x = obs[group][key]
            keep = None
            if (
                self._joint_keep is not None
                and group == "agent"
                and key in ("qpos", "qvel")
                and x.shape[-1] == self._n_joints
            ):
                keep = self._joint_keep.to(x.device)
            plan.append((group, key, keep))
        self._plan = tuple(plan)
        return self._plan


def camera_frames(
    sensor_data: Mapping[str, Mapping[str, torch.Tensor]], camera: str, kind: str
) -> torch.Tensor:
    """One camera's frames, channels first: rgb ``(B, H, W, 3)`` uint8 -> ``(B, 3, H, W)``;
    depth ``(B, H, W, 1)`` int16 -> ``(B, 1, H, W)``."""
    return sensor_data[camera][kind].permute(0, 3, 1, 2).contiguous()
