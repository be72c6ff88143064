"""Top-down grasps of the MiniHAB objects: where the gripper goes and how the object then sits in it.

Gripper frame (``gripper_link``, the finger-pad centre): x is the approach axis (palm to
fingertips), y the closing axis. A top-down grasp points x down; with Fetch's roll joints at zero
the closing axis is horizontal and perpendicular to the arm, ``y = (-sin psi, cos psi, 0)`` for an
arm pointing along ``psi``.

- Apple: pads 1 cm above the centre (the palm, 3.2 cm behind the pads, clears the top).
- Bowl: the fingers straddle the wall 1.4 cm below the rim (palm above the rim, fingertips
  clear of the bowl's floor), at the point where the wall is tangent to the arm's direction, so
  the closing axis is radial with the wrist roll at zero (the resting roll). The bowl's centre is
  then on the gripper's +y side.
"""

from __future__ import annotations

import math

import numpy as np

from .objects import ObjectSet

__all__ = [
    "APPLE_GRASP_ABOVE_CENTRE",
    "BOWL_GRASP_BELOW_RIM",
    "apple_grasp_point",
    "bowl_grasp_point",
    "grasp_in_gripper",
    "gripper_action",
    "held_finger_opening",
    "release_opening",
]

APPLE_GRASP_ABOVE_CENTRE = 0.01
BOWL_GRASP_BELOW_RIM = 0.014
# Bowl axis (its frame's z) along the gripper's -x, its x along the gripper's y: (w, x, y, z).
_BOWL_IN_GRIPPER_Q = np.array([0.5, -0.5, -0.5, 0.5])


def apple_grasp_point(centre: np.ndarray) -> np.ndarray:
    """Gripper origin target ``(3,)`` for an apple centred at ``centre`` (any frame, z up)."""
    return np.asarray(centre, dtype=np.float64) + np.array([0.0, 0.0, APPLE_GRASP_ABOVE_CENTRE])


def bowl_grasp_point(
    origin: np.ndarray, radius: float, wall: float, height: float, pan_xy: np.ndarray
) -> np.ndarray | None:
    """Gripper origin target ``(3,)`` on the bowl's wall, seen from the arm's pan axis at ``pan_xy``.

    ``origin`` is the bowl's underside centre; all in one frame with z up. ``None`` if the pan
    axis is inside the bowl's wall circle.
    """
    mid = radius - wall / 2
    c = np.asarray(origin[:2], dtype=np.float64) - np.asarray(pan_xy, dtype=np.float64)
    d = float(np.linalg.norm(c))
    if d <= mid:
        return None
    # Tangent point to the right of the centre: the centre then lies on the closing axis' + side.
    psi = math.atan2(c[1], c[0]) - math.asin(mid / d)
    length = math.sqrt(d * d - mid * mid)
    xy = np.asarray(pan_xy) + length * np.array([math.cos(psi), math.sin(psi)])
    return np.array([xy[0], xy[1], float(origin[2]) + height - BOWL_GRASP_BELOW_RIM])


def grasp_in_gripper(obj: str, objects: ObjectSet) -> tuple[np.ndarray, np.ndarray]:
    """Object pose in the gripper frame after the top-down grasp: ``(p (3,), q (4,) wxyz)``."""
    if obj == "apple":
        return np.array([APPLE_GRASP_ABOVE_CENTRE, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0])
    if obj == "bowl":
        b = objects.bowl
        p = np.array([b.height - BOWL_GRASP_BELOW_RIM, b.radius - b.wall / 2, 0.0])
        return p, _BOWL_IN_GRIPPER_Q.copy()
    raise KeyError(f"no grasp defined for object {obj!r}; expected 'apple' or 'bowl'")


def held_finger_opening(obj: str, objects: ObjectSet) -> float:
    """Finger joint position (m, each finger; the pad gap is twice this) touching the held object."""
    if obj == "apple":
        r = objects.apple.radius
        return math.sqrt(r * r - APPLE_GRASP_ABOVE_CENTRE**2)
    if obj == "bowl":
        return objects.bowl.wall / 2
    raise KeyError(f"no grasp defined for object {obj!r}; expected 'apple' or 'bowl'")


def release_opening(obj: str, objects: ObjectSet) -> float:
    """Finger position that lets go of a held object without opening wide.

    Fully open, the fingers' outsides (1.4 cm thick) would touch the inside of the bowl an apple
    is dropped into, and shove the light bowl.
    """
    return held_finger_opening(obj, objects) + 0.01


def gripper_action(finger: float) -> float:
    """Normalized gripper action whose absolute target is ``finger`` (m, each finger).

    ManiSkill maps the action [-1, 1] linearly onto finger targets [-0.01, 0.05] m.
    """
    return float(np.clip((finger + 0.01) / 0.03 - 1.0, -1.0, 1.0))
