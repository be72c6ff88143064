"""What every MiniHAB demonstrator decides with: the step's :class:`Decision`, the shared
tolerances and the arm helpers the skill demonstrators (:mod:`.skills`: Pick, Place) and the
furniture demonstrators (:mod:`.furniture`: Open, Close) both build on. Neither of those imports
the other's decisions: both import this module.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..layout import wrap_angle
from .arm import ARM_REST, TORSO_REST, joint_action
from .state import Snapshot

__all__ = [
    "CARTESIAN_GAIN",
    "EMPTY",
    "NEAR",
    "PRESHAPE_HEADING",
    "ZONE",
    "Decision",
    "base_offset",
    "lead_target",
    "search_radius",
    "standing",
]

#: fingers below this opening (m) are closed on nothing
EMPTY = 0.0025
#: the arm pre-shapes once the base heads this straight (rad) along its route
PRESHAPE_HEADING = 0.4
#: along (m), lateral (m), yaw (rad): the base counts as standing at its stand pose
NEAR = (0.05, 0.07, 0.07)
#: an engaged arm keeps the base still within this distance (m, and rad of yaw) of the stand pose
ZONE = 0.12
#: joint feedback settles short of a Cartesian target under gravity: the target is led by this
#: share of the remaining error
CARTESIAN_GAIN = 0.6


@dataclass(frozen=True)
class Decision:
    """One step's choice: a phase name (for logs and tests), arm joint targets ``(7,)``, the
    gripper target (+1 open, -1 squeeze), the base command ``(forward, yaw)``, whether the arm
    joints move in step (:func:`~.arm.joint_action`) and the torso height target."""

    phase: str
    arm: np.ndarray
    gripper: float
    base: tuple[float, float] = (0.0, 0.0)
    coordinated: bool = False
    torso: float = TORSO_REST

    def action(self, s: Snapshot) -> np.ndarray:
        """The 11-D action ``[arm 7, gripper, torso, base forward, base yaw]`` in [-1, 1]."""
        arm, torso = joint_action(s.qpos, self.arm, self.torso, coordinated=self.coordinated)
        return np.array([*arm, self.gripper, torso, *self.base], dtype=np.float32)


def lead_target(point: np.ndarray, tcp: np.ndarray) -> np.ndarray:
    """``point`` (world, ``(3,)``), led by the remaining Cartesian error once the gripper is
    within 6 cm of it (at most 3 cm per axis), so that the arm's sag under gravity is cancelled."""
    point = np.asarray(point, dtype=np.float64)
    err = point - tcp
    if np.linalg.norm(err) < 0.06:
        point = point + np.clip(CARTESIAN_GAIN * err, -0.03, 0.03)
    return point


def search_radius(
    pan: np.ndarray,
    target_xy: np.ndarray,
    offsets: Sequence[float],
    solve: Callable[[np.ndarray], np.ndarray | None],
) -> np.ndarray:
    """Arm joints for the first reachable point on the radius from the shoulder's pan axis ``pan``
    ``(2,)`` through ``target_xy`` ``(2,)``, trying its distance changed by each of ``offsets``
    in turn (too close: the elbow limit; too far: out of reach). ``solve(xy)`` gives joints or
    ``None``; the rest pose when none is reachable (a jump to some fallback pose would swing the
    arm through the scene)."""
    radial = target_xy - pan
    r = float(np.linalg.norm(radial))
    for change in offsets:
        q = solve(pan + radial * max(r + change, 0.05) / max(r, 1e-9))
        if q is not None:
            return q
    return ARM_REST


def base_offset(s: Snapshot, stand: np.ndarray) -> tuple[float, float, float, np.ndarray]:
    """Where the base is relative to the stand pose ``(x, y, yaw)``: ``(along, lateral, |yaw
    error|, planar offset (2,))``, along and lateral in the stand pose's heading."""
    heading = np.array([np.cos(stand[2]), np.sin(stand[2])])
    rel = s.base[:2] - stand[:2]
    along, lateral = float(rel @ heading), float(rel @ [-heading[1], heading[0]])
    return along, lateral, abs(float(wrap_angle(s.base[2] - stand[2]))), rel


def standing(along: float, lateral: float, yaw: float, near: Sequence[float] = NEAR) -> bool:
    """The base counts as standing at its pose: each offset within ``near``."""
    return abs(along) < near[0] and abs(lateral) < near[1] and yaw < near[2]
