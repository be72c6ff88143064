"""The articulated piece an Open/Close skill works on, as batched tensors (the env's view of it)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from mani_skill.utils.structs import Articulation, Link, Pose

from .furniture import DoorSpec, DrawerSpec, furniture
from .scene import Kitchen

__all__ = ["FurnitureTarget"]


@dataclass
class FurnitureTarget:
    """The drawer or fridge door of a built kitchen.

    Attributes:
        spec: its geometry (:mod:`.furniture`).
        articulation: the counter or the fridge (one active joint each).
        link: the moving link (drawer, door), which carries the handle.
    """

    spec: DrawerSpec | DoorSpec
    articulation: Articulation
    link: Link

    @classmethod
    def of(cls, kitchen: Kitchen, name: str) -> FurnitureTarget:
        """The ``"drawer"`` (in the counter) or the ``"fridge"`` door of ``kitchen``."""
        spec = furniture(name)
        art = kitchen.counter if name == "drawer" else kitchen.fridge
        return cls(spec, art, art.links[1])

    def qpos(self) -> torch.Tensor:
        """Joint position ``(B,)`` (metres for the drawer, radians for the door; 0 closed)."""
        return self.articulation.get_qpos()[:, 0]

    def qvel(self) -> torch.Tensor:
        """Joint velocity ``(B,)``."""
        return self.articulation.get_qvel()[:, 0]

    def limits(self) -> torch.Tensor:
        """Joint range ``(B, 2)``."""
        return self.articulation.get_qlimits()[:, 0, :]

    def handle_pose(self) -> Pose:
        """The handle's pose (world): its grasp point, with the moving link's orientation."""
        local = torch.tensor(self.spec.handle_closed, dtype=torch.float32)
        # The link frame is the world frame of the closed piece (see .furniture).
        pose = self.link.pose  # one read: each is a pose fetch and a few tensor ops
        return pose * Pose.create_from_pq(p=local.to(pose.p.device))

    def set_qpos(self, env_idx: torch.Tensor, q: torch.Tensor) -> None:
        """Set the joint of sub-envs ``env_idx`` to ``q`` ``(len(env_idx),)``, at rest."""
        qpos = self.articulation.get_qpos()[env_idx].clone()
        qpos[:, 0] = q
        self.articulation.set_qpos(qpos)
        self.articulation.set_qvel(torch.zeros_like(qpos))
