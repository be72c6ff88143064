"""The privileged state the MiniHAB demonstrators read, as numpy, for one sub-env."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..objects import ObjectSet
from .arm import Frame

__all__ = ["Snapshot", "snapshot"]


@dataclass(frozen=True)
class Snapshot:
    """Sim state of sub-env ``i`` at the current step (world frame, metres/radians).

    Attributes:
        verb, obj: the skill (``"pick"``/``"place"``/``"open"``/``"close"``; ``"apple"``/``"bowl"``
            or, for Open/Close, ``"drawer"``/``"fridge"``).
        base: ``(x, y, yaw)`` of the base; ``base_z`` the height of its frame.
        qpos: Fetch's 15-D joint positions (virtual base joints first).
        tcp: gripper origin (finger-pad centre) ``(3,)``.
        obj_pos: the skill object's origin ``(3,)`` (Open/Close: the handle's grasp point);
            ``obj_quat`` its orientation (wxyz).
        held: the env's is_grasped check.
        goal: Place goal ``(3,)`` (``None`` otherwise).
        objects: the episode's object sizes.
        joint: Open/Close: the drawer's or door's joint position (0 closed); ``joint_vel`` its
            rate.
    """

    verb: str
    obj: str
    base: np.ndarray
    base_z: float
    qpos: np.ndarray
    tcp: np.ndarray
    obj_pos: np.ndarray
    obj_quat: np.ndarray
    held: bool
    goal: np.ndarray | None
    objects: ObjectSet
    joint: float = 0.0
    joint_vel: float = 0.0

    @property
    def frame(self) -> Frame:
        """The current base frame."""
        return Frame(np.array([self.base[0], self.base[1], self.base_z]), float(self.base[2]))

    def tcp_in_object(self) -> np.ndarray:
        """The gripper origin in the object's frame ``(3,)``."""
        w, x, y, z = self.obj_quat
        rot = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        return rot.T @ (self.tcp - self.obj_pos)

    @property
    def finger(self) -> float:
        """Half the finger gap (mean of the two finger joints; 0.05 open, 0 closed on nothing).

        The mean, because a thin bowl wall can sit off-centre between the pads.
        """
        return float(0.5 * (self.qpos[-1] + self.qpos[-2]))


def _np(x) -> np.ndarray:
    return x.detach().cpu().double().numpy()


def snapshot(env, i: int) -> Snapshot:
    """Read sub-env ``i`` of a :class:`~.env.MiniHABEnv` (the unwrapped ManiSkill env)."""
    agent = env.agent
    qpos = _np(agent.robot.get_qpos()[i])
    verb = env.skill.verb
    target = env.target_pose()
    return Snapshot(
        verb=verb,
        obj=env.skill.obj,
        base=qpos[:3].copy(),
        base_z=float(_np(agent.base_link.pose.p[i])[2]),
        qpos=qpos,
        tcp=_np(agent.tcp.pose.p[i]),
        obj_pos=_np(target.p[i]),
        obj_quat=_np(target.q[i]),
        held=bool(env.is_grasped()[i]),
        goal=_np(env.goal_pos[i]) if verb == "place" else None,
        objects=env.object_sets[i],
        joint=float(env.furniture.qpos()[i]) if env.articulated else 0.0,
        joint_vel=float(env.furniture.qvel()[i]) if env.articulated else 0.0,
    )
