"""Arm and gripper commands for the MiniHAB demonstrators: frames, IK targets, joint feedback.

``pd_joint_delta_pos`` does not accumulate targets (each step's target is the current joint
position plus the delta) and its PD is overdamped, so a joint moves only part of the commanded
delta per step and action 0 does not hold a position against gravity. The demonstrators therefore
command ``clip(k * (q_target - q), -1, 1)`` every step toward joint targets from IK.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import REST_QPOS
from ..kinematics import FetchArmIK

__all__ = [
    "ARM_REST",
    "GRIPPER_CLOSE",
    "GRIPPER_OPEN",
    "TORSO_REST",
    "ArmTargets",
    "Frame",
    "joint_action",
]

#: Resting arm joints (ManiSkill's "rest" keyframe), in arm-action order.
ARM_REST = np.array([REST_QPOS[2], REST_QPOS[4], REST_QPOS[5], REST_QPOS[6], *REST_QPOS[7:]])
TORSO_REST = REST_QPOS[0]
GRIPPER_OPEN, GRIPPER_CLOSE = 1.0, -1.0  # absolute targets: 0.05 m (10 cm gap) and squeeze
_ARM_QPOS = [5, 7, 8, 9, 10, 11, 12]  # arm joints inside Fetch's 15-D qpos
_TORSO_QPOS = 3
_ARM_GAIN = 2.0 / 0.1  # per radian of error; the action's full scale is 0.1 rad
_TORSO_GAIN = 2.0 / 0.1


@dataclass(frozen=True)
class Frame:
    """A planar base frame: origin ``(x, y, z)`` and yaw, in the world."""

    origin: np.ndarray
    yaw: float

    def to_local(self, p: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        d = np.asarray(p, dtype=np.float64) - self.origin
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])

    def to_world(self, p: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return self.origin + np.array([c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]])


def arm_qpos(qpos: np.ndarray) -> np.ndarray:
    """The 7 arm joints (action order) from Fetch's 15-D qpos."""
    return np.asarray(qpos)[_ARM_QPOS]


def joint_action(
    qpos: np.ndarray,
    arm_target: np.ndarray,
    torso_target: float = TORSO_REST,
    coordinated: bool = False,
) -> tuple[np.ndarray, float]:
    """Normalized arm ``(7,)`` and torso actions driving ``qpos (15,)`` toward the targets.

    ``coordinated`` scales the arm's command as a whole instead of clipping each joint: the
    joints then arrive together along a straight line in joint space, which keeps the gripper
    near the straight Cartesian line between nearby targets (clipped joints each run at full
    speed and bend that path, by up to 20 cm near the arm's full reach).
    """
    err = np.asarray(arm_target) - arm_qpos(qpos)
    # The two roll joints are continuous: take the short way round.
    err[[2, 4, 6]] = (err[[2, 4, 6]] + np.pi) % (2 * np.pi) - np.pi
    arm = _ARM_GAIN * err
    if coordinated:
        arm = arm / max(1.0, float(np.abs(arm).max()))
    arm = np.clip(arm, -1.0, 1.0)
    torso = float(np.clip(_TORSO_GAIN * (torso_target - qpos[_TORSO_QPOS]), -1.0, 1.0))
    return arm, torso


class ArmTargets:
    """Top-down IK targets for gripper positions given in some base frame."""

    def __init__(self, ik: FetchArmIK | None = None) -> None:
        self.ik = ik or FetchArmIK()

    @property
    def pan_axis(self) -> np.ndarray:
        """``(x, y)`` of the shoulder pan axis in the base frame."""
        return np.array([self.ik.geo.pan_x, 0.0])

    def top_down(
        self, frame: Frame, world_point: np.ndarray, torso: float = TORSO_REST
    ) -> np.ndarray | None:
        """Arm joints placing the gripper origin at ``world_point`` pointing down, seen from ``frame``."""
        sol = self.ik.solve(frame.to_local(world_point), torso)
        return None if sol is None else sol.q
