"""Fetch arm inverse kinematics in the base frame (top-down grasps; any approach pitch).

Why a closed-form seed plus library refinement: with the two roll joints at zero, Fetch's arm is
planar (shoulder pan, then three pitch joints), so a top-down grasp has a closed-form solution:
pan toward the target, shoulder lift + elbow as a two-link arm reaching the wrist point 0.305 m
above the gripper, wrist flex keeping the gripper vertical. That picks the right branch (elbow
up, gripper down) every time. Damped least squares from the current configuration, tried first in
a prototype, wandered into joint limits and other branches on some targets. The closed form's
constants are read from the URDF here, and :class:`pytorch_kinematics` (a maintained library that
ManiSkill already depends on) computes forward kinematics and Jacobians of the real URDF chain: each
seed is checked with FK, and refined with a few damped Gauss-Newton steps if it misses by more than
``tol``. That guards against the closed form's assumptions drifting from the model. The FK check
costs about 0.4 ms on one CPU core and a Jacobian step about 1.5 ms.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

__all__ = ["ARM_JOINTS", "ArmSolution", "FetchArmIK", "fetch_urdf_path"]

ARM_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
)
_PITCH = (1, 3, 5)  # shoulder lift, elbow, wrist flex: the joints that move in the arm plane


def fetch_urdf_path() -> str:
    """The Fetch URDF shipped inside the mani-skill wheel."""
    from mani_skill import PACKAGE_ASSET_DIR

    return f"{PACKAGE_ASSET_DIR}/robots/fetch/fetch.urdf"


@dataclass(frozen=True)
class _Geometry:
    """URDF offsets the closed form needs (metres, base frame with the torso at 0)."""

    pan_x: float  # shoulder pan axis, x in the base frame
    lift_r: float  # shoulder lift axis: radial offset from the pan axis ...
    lift_z: float  # ... and height
    upper: float  # shoulder lift -> elbow
    fore: float  # elbow -> wrist flex
    hand: float  # wrist flex -> gripper_link origin (the finger-pad centre)
    limits: dict[str, tuple[float, float]]


def _origins(urdf: str) -> tuple[dict[str, np.ndarray], dict[str, tuple[float, float]]]:
    root = ET.parse(urdf).getroot()
    origins, limits = {}, {}
    for joint in root.iter("joint"):
        origin = joint.find("origin")
        xyz = origin.get("xyz", "0 0 0") if origin is not None else "0 0 0"
        origins[joint.get("name")] = np.array([float(v) for v in xyz.split()])
        lim = joint.find("limit")
        if lim is not None and lim.get("lower") is not None and joint.get("type") != "continuous":
            limits[joint.get("name")] = (float(lim.get("lower")), float(lim.get("upper")))
    return origins, limits


@lru_cache(maxsize=1)
def _geometry(urdf: str) -> _Geometry:
    o, limits = _origins(urdf)
    for name in (
        "upperarm_roll_joint",
        "elbow_flex_joint",
        "forearm_roll_joint",
        "wrist_flex_joint",
        "wrist_roll_joint",
        "gripper_axis",
    ):
        if abs(o[name][1]) > 1e-9 or abs(o[name][2]) > 1e-9:
            raise ValueError(
                f"{urdf}: joint {name!r} has an off-axis origin {o[name].tolist()}; "
                "the planar closed form does not apply"
            )
    pan = o["torso_lift_joint"] + o["shoulder_pan_joint"]
    lift = o["shoulder_lift_joint"]
    return _Geometry(
        pan_x=float(pan[0]),
        lift_r=float(lift[0]),
        lift_z=float(pan[2] + lift[2]),
        upper=float(o["upperarm_roll_joint"][0] + o["elbow_flex_joint"][0]),
        fore=float(o["forearm_roll_joint"][0] + o["wrist_flex_joint"][0]),
        hand=float(o["wrist_roll_joint"][0] + o["gripper_axis"][0]),
        limits={j: limits[j] for j in ARM_JOINTS if j in limits},
    )


@dataclass(frozen=True)
class ArmSolution:
    """Arm joints ``q (7,)`` in :data:`ARM_JOINTS` order and the FK position error in metres."""

    q: np.ndarray
    error: float


class FetchArmIK:
    """Top-down IK for Fetch's arm (see the module docstring).

    Args:
        urdf: Fetch URDF (default: the one in the mani-skill wheel).
        tol: largest FK position error (m) accepted without refinement.
    """

    def __init__(self, urdf: str | None = None, tol: float = 1e-3) -> None:
        import pytorch_kinematics as pk

        self.urdf = urdf or fetch_urdf_path()
        self.geo = _geometry(self.urdf)
        with open(self.urdf, "rb") as f:
            # Rooted at torso_lift_link, pytorch_kinematics includes the torso joint itself, so
            # the chain maps [torso, 7 arm joints] to the gripper pose in the base frame.
            self.chain = pk.build_serial_chain_from_urdf(
                f.read(), "gripper_link", "torso_lift_link"
            )
        self.chain = self.chain.to(dtype=torch.float64)
        self.tol = tol

    def fk(self, torso: float, q: np.ndarray) -> np.ndarray:
        """Gripper pose ``(4, 4)`` in the base frame for torso height ``torso`` and arm ``q (7,)``."""
        th = torch.as_tensor(np.concatenate([[torso], q]), dtype=torch.float64).unsqueeze(0)
        return self.chain.forward_kinematics(th).get_matrix()[0].numpy()

    def closed_form(
        self, target: np.ndarray, torso: float, roll: float = 0.0, pitch: float = math.pi / 2
    ) -> np.ndarray | None:
        """Closed-form solution for the gripper origin at ``target (3,)`` (base frame).

        ``pitch`` is the approach axis' angle below the horizontal, in the arm's vertical plane:
        ``pi / 2`` points the gripper straight down (top-down grasps), ``0`` straight ahead
        (e.g. a drawer handle). Returns ``q (7,)``, or ``None`` when the wrist point is out of
        reach or a joint limit is hit.
        """
        g = self.geo
        dx, dy = float(target[0]) - g.pan_x, float(target[1])
        pan = math.atan2(dy, dx)
        # The wrist flex axis sits `hand` behind the gripper origin along the approach axis.
        reach = math.hypot(dx, dy) - g.hand * math.cos(pitch) - g.lift_r
        down = (g.lift_z + torso) - (float(target[2]) + g.hand * math.sin(pitch))
        cos_e = (reach**2 + down**2 - g.upper**2 - g.fore**2) / (2 * g.upper * g.fore)
        if not -1.0 <= cos_e <= 1.0:
            return None
        elbow = math.acos(cos_e)  # positive pitch = bends down: the elbow stays above the wrist
        lift = math.atan2(down, reach) - math.atan2(
            g.fore * math.sin(elbow), g.upper + g.fore * math.cos(elbow)
        )
        flex = pitch - lift - elbow  # the pitch joints add up to the approach angle
        q = np.array([pan, lift, 0.0, elbow, 0.0, flex, roll])
        return q if self._within_limits(q) else None

    def _within_limits(self, q: np.ndarray) -> bool:
        for name, value in zip(ARM_JOINTS, q, strict=True):
            lo, hi = self.geo.limits.get(name, (-math.inf, math.inf))
            if not lo <= value <= hi:
                return False
        return True

    def refine(
        self,
        target: np.ndarray,
        torso: float,
        q: np.ndarray,
        pitch: float = math.pi / 2,
        iters: int = 5,
    ) -> ArmSolution:
        """Damped Gauss-Newton on the URDF chain: gripper origin to ``target``, approach axis at
        ``pitch`` below the horizontal. Only the pan and the three pitch joints move (the rolls
        stay at their seed values)."""
        q = np.array(q, dtype=np.float64)
        cols = [0, *_PITCH]
        err, approach = self._residual(target, torso, q, pitch)
        for _ in range(iters):
            if np.linalg.norm(err[:3]) < self.tol * 0.1:
                break
            th = torch.as_tensor(np.concatenate([[torso], q]), dtype=torch.float64).unsqueeze(0)
            jac = self.chain.jacobian(th)[0].numpy()[:, 1:]  # (6, 7) arm columns, base frame
            # Rotation about the approach axis does not matter: project it out.
            spin = np.eye(3) - np.outer(approach, approach)
            a = np.vstack([jac[:3, cols], spin @ jac[3:, cols]])
            step = np.linalg.solve(a.T @ a + 1e-4 * np.eye(len(cols)), a.T @ err)
            q[cols] += step
            err, approach = self._residual(target, torso, q, pitch)
        return ArmSolution(q, float(np.linalg.norm(err[:3])))

    def _residual(
        self, target: np.ndarray, torso: float, q: np.ndarray, pitch: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Position error ``(3,)`` and approach-axis rotation error ``(3,)``, stacked ``(6,)``,
        and the current approach axis (the gripper's x) ``(3,)``."""
        m = self.fk(torso, q)
        pos = np.asarray(target) - m[:3, 3]
        approach = m[:3, 0]
        # The arm plane through the target (a constant: the Gauss-Newton step stays exact).
        heading = math.atan2(float(target[1]), float(target[0]) - self.geo.pan_x)
        wanted = np.array(
            [
                math.cos(pitch) * math.cos(heading),
                math.cos(pitch) * math.sin(heading),
                -math.sin(pitch),
            ]
        )
        return np.concatenate([pos, np.cross(approach, wanted)]), approach

    def solve(
        self, target: np.ndarray, torso: float, roll: float = 0.0, pitch: float = math.pi / 2
    ) -> ArmSolution | None:
        """IK for the gripper origin at ``target`` (base frame) with the approach at ``pitch``:
        closed-form seed, checked (and if needed refined) on the URDF chain."""
        q = self.closed_form(target, torso, roll, pitch)
        if q is None:
            return None
        err = float(np.linalg.norm(self._residual(target, torso, q, pitch)[0][:3]))
        if err <= self.tol:
            return ArmSolution(q, err)
        sol = self.refine(target, torso, q, pitch)
        return sol if sol.error <= self.tol and self._within_limits(sol.q) else None
