"""Feedback policies of the MiniHAB demonstrators: a :class:`~.state.Snapshot` -> 11-D action.

No memory and no replayed trajectory: each step's phase is read off the state (is the object held,
is the base at its stand pose, where is the gripper relative to the grasp point, how open are the
fingers), so the policies can label any state a different policy led to (DAgger).

Coordination: while the base drives, the arm pre-shapes to the pre-grasp configuration computed
in the *final standing frame* (in the current base frame the target would sweep as the base turns);
during the first turn toward the route the arm stays at rest, which is high above every fixture.
Once the base stands, targets are taken in the current base frame and the base holds still.
"""

from __future__ import annotations

import numpy as np

from ..grasps import (
    BOWL_GRASP_BELOW_RIM,
    apple_grasp_point,
    bowl_grasp_point,
    gripper_action,
    held_finger_opening,
    release_opening,
)
from ..layout import TABLE, fixture_under, nearest_access, stand_pose
from .arm import ARM_REST, GRIPPER_CLOSE, GRIPPER_OPEN, ArmTargets, Frame
from .core import (
    CARTESIAN_GAIN,
    EMPTY,
    NEAR,
    PRESHAPE_HEADING,
    ZONE,
    Decision,
    base_offset,
    lead_target,
    search_radius,
    standing,
)
from .furniture import FurniturePolicy
from .nav import NavConfig, drive_to
from .state import Snapshot

__all__ = ["SkillPolicy"]

PRE = 0.10  # pre-grasp / pre-place height above the grasp point (m)
DROP = 0.012  # Place releases the object this high above its goal (m)
LIFT = 0.12  # after a grasp, the gripper rises to this height above the support before resting
_OPEN = 0.045  # fingers above this are "open"
_RADIAL_SEARCH = [0.0, *(d for k in range(1, 16) for d in (-0.02 * k, 0.02 * k))]
_UP = np.array([0.0, 0.0, 1.0])
_COACH_LATERAL = 0.12  # coach: the base counts as standing this far (m) to the side of its pose


class SkillPolicy:
    """The demonstrators of every MiniHAB skill over one :class:`ArmTargets` (the IK is shared
    between calls): Pick and Place here, Open and Close in :class:`~.furniture.FurniturePolicy`.

    ``policy(snapshot)`` returns the action; :meth:`decide` also tells which phase chose it.

    Args:
        arm: the IK (shared between calls).
        coach: label for a learner (DAgger) rather than demonstrate: a base that arrives up to
            12 cm (instead of 5-7 cm) to the side of its stand pose counts as standing, so the
            label is "work from here" (the arm works in the current base frame) instead of the
            exact demonstrator's long back-up-and-re-enter manoeuvre, which a learner whose base
            stops a few centimetres off cannot tell apart from standing (He et al., 2012, "imitation
            learning by coaching"). Pick and Place only.
    """

    def __init__(self, arm: ArmTargets | None = None, coach: bool = False) -> None:
        self.arm = arm or ArmTargets()
        self.coach = coach
        # The coach differs only in how far to the side the base may stand: in the navigation's
        # arrival test and in the "base counts as standing" zone.
        lateral = _COACH_LATERAL if coach else NEAR[1]
        self.near = (NEAR[0], lateral, NEAR[2])
        self.nav = NavConfig(arrive_lateral=lateral) if coach else NavConfig()
        self.furniture = FurniturePolicy(self.arm)

    def __call__(self, s: Snapshot) -> np.ndarray:
        return self.decide(s).action(s)

    def decide(self, s: Snapshot) -> Decision:
        if s.verb in ("open", "close"):
            return self.furniture.decide(s)
        held = s.held or self._in_hand(s)
        if s.verb == "pick":
            return self._carry_to_rest(s) if held else self._pick(s)
        if held:
            return self._place(s)
        if np.linalg.norm(s.obj_pos - s.goal) < 0.12:
            return self._retreat(s)
        return self._pick(s)  # dropped on the way: grasp it again, then carry on placing

    # -- shared pieces ----------------------------------------------------------------------
    def _in_hand(self, s: Snapshot) -> bool:
        """Fingers closed on the object at its grasp spot.

        The env's contact test (30 degrees, 0.5 N) flickers while a grasped bowl swings; opening
        the hand on such a flicker would drop it.
        """
        if not EMPTY < s.finger < held_finger_opening(s.obj, s.objects) + 0.004:
            return False  # not yet closed on it: lifting now would pull it out of a loose grip
        local = s.tcp_in_object()
        if s.obj == "apple":
            return bool(np.linalg.norm(local) < s.objects.apple.radius * 0.8)
        b = s.objects.bowl
        radial = abs(float(np.hypot(local[0], local[1])) - (b.radius - b.wall / 2))
        return bool(radial < 0.015 and abs(local[2] - (b.height - BOWL_GRASP_BELOW_RIM)) < 0.03)

    def _ik(self, frame: Frame, point: np.ndarray) -> np.ndarray:
        """Top-down joints for ``point`` (world); out of reach, the nearest reachable point on the
        same radius from the shoulder (a jump to some fallback pose would swing the arm through
        the scene)."""
        point = np.asarray(point, dtype=np.float64)
        pan = frame.to_world(np.array([*self.arm.pan_axis, 0.0]))[:2]
        return search_radius(
            pan,
            point[:2],
            _RADIAL_SEARCH,
            lambda xy: self.arm.top_down(frame, np.array([*xy, point[2]])),
        )

    def _grasp_point(
        self, s: Snapshot, frame: Frame, origin: np.ndarray | None = None
    ) -> np.ndarray | None:
        """Where the gripper origin grasps the object (world), seen from ``frame``'s pan axis."""
        origin = s.obj_pos if origin is None else origin
        if s.obj == "apple":
            return apple_grasp_point(origin)
        b = s.objects.bowl
        pan = frame.to_world(np.array([*self.arm.pan_axis, 0.0]))[:2]
        return bowl_grasp_point(origin, b.radius, b.wall, b.height, pan)

    def _hold(self, frame: Frame, point: np.ndarray, s: Snapshot) -> np.ndarray:
        """Joints that bring the gripper to ``point`` despite the arm's sag.

        Joint feedback settles a centimetre or two off the IK target under gravity; near the
        target, the target is led by the remaining Cartesian error (bounded) to cancel it.
        """
        return self._ik(frame, lead_target(point, s.tcp))

    @staticmethod
    def _stand_frame(stand: np.ndarray, s: Snapshot) -> Frame:
        return Frame(np.array([stand[0], stand[1], s.base_z]), float(stand[2]))

    def _in_zone(self, s: Snapshot, stand: np.ndarray, point: np.ndarray) -> bool:
        """Base at the stand pose (looser than the navigation's own arrival test, so coasting a
        centimetre past it does not restart the drive), or close to it with the gripper already
        down at ``point``: then the base must not move; the arm works in the current frame."""
        along, lateral, yaw, rel = base_offset(s, stand)
        if standing(along, lateral, yaw, self.near):
            return True
        close = np.linalg.norm(rel) < ZONE and yaw < ZONE
        engaged = np.linalg.norm(s.tcp[:2] - point[:2]) < 0.1 and s.tcp[2] < point[2] + 1.2 * PRE
        return bool(close and engaged)

    def _approach(
        self, s: Snapshot, stand: np.ndarray, point_in_stand: np.ndarray, gripper: float
    ) -> Decision:
        """Drive to ``stand``; pre-shape the arm over ``point_in_stand`` in the standing frame."""
        nav = drive_to(s.base, stand, self.nav)
        preshape = abs(nav.heading_error) < PRESHAPE_HEADING or nav.distance < 0.6
        if not preshape:
            return Decision("turn", ARM_REST, gripper, (nav.forward, nav.yaw))
        arm_q = self._ik(self._stand_frame(stand, s), np.asarray(point_in_stand) + _UP * PRE)
        return Decision("drive", arm_q, gripper, (nav.forward, nav.yaw))

    # -- pick -------------------------------------------------------------------------------
    def _pick(self, s: Snapshot) -> Decision:
        spec = s.objects.apple if s.obj == "apple" else s.objects.bowl
        fixture = fixture_under(s.obj_pos[:2], s.obj_pos[2] - spec.bottom_offset)
        if fixture is None:  # on the floor or in the air: nothing a top-down grasp can do
            return Decision("unreachable", ARM_REST, GRIPPER_OPEN)
        stand = stand_pose(s.obj_pos[:2], fixture, nearest_access(fixture, s.obj_pos[:2]))
        target = self._grasp_point(s, self._stand_frame(stand, s))
        here = self._grasp_point(s, s.frame)
        if target is None or here is None:
            return Decision("unreachable", ARM_REST, GRIPPER_OPEN)
        if not self._in_zone(s, stand, here):
            return self._approach(s, stand, target, GRIPPER_OPEN)
        return self._grasp(s, here)

    def _grasp(self, s: Snapshot, point: np.ndarray) -> Decision:
        """Base standing: pre-grasp above ``point``, descend, close; reopen and retry on a miss."""
        frame = s.frame
        tcp, g = frame.to_local(s.tcp), frame.to_local(point)
        e_xy, dz = float(np.linalg.norm(tcp[:2] - g[:2])), float(tcp[2] - g[2])
        above = np.asarray(point) + _UP * PRE
        if s.finger < _OPEN:  # closing, or closed on nothing
            if s.finger > EMPTY and e_xy < 0.03 and abs(dz) < 0.03:
                return Decision("close", self._hold(frame, point, s), GRIPPER_CLOSE)
            return Decision("reopen", self._hold(frame, above, s), GRIPPER_OPEN)
        if e_xy < 0.012 and dz < 0.006:
            return Decision("close", self._hold(frame, point, s), GRIPPER_CLOSE)
        if e_xy < 0.015 or (e_xy < 0.04 and dz < PRE - 0.02):
            xy = point[:2] + CARTESIAN_GAIN * (point[:2] - s.tcp[:2])
            step = np.array([*xy, max(point[2], s.tcp[2] - 0.025)])
            return Decision("descend", self._ik(frame, step), GRIPPER_OPEN)
        if dz < 0.7 * PRE:  # low and off to the side: rise before moving over
            return Decision("rise", self._ik(frame, np.array([*s.tcp[:2], above[2]])), GRIPPER_OPEN)
        return Decision("pregrasp", self._hold(frame, above, s), GRIPPER_OPEN)

    def _carry_to_rest(self, s: Snapshot) -> Decision:
        """Holding: lift clear of the support, then bring the arm to rest; the base stays."""
        support = fixture_under(s.tcp[:2], s.tcp[2] - 0.01, tol=LIFT)
        if support is not None:
            lift = np.array([*s.tcp[:2], support.height + LIFT + 0.02])
            return Decision("lift", self._ik(s.frame, lift), GRIPPER_CLOSE)
        return Decision("rest", ARM_REST, GRIPPER_CLOSE)

    # -- place ------------------------------------------------------------------------------
    def _place(self, s: Snapshot) -> Decision:
        fixture = fixture_under(s.goal[:2], s.goal[2]) or TABLE
        stand = stand_pose(s.goal[:2], fixture, nearest_access(fixture, s.goal[:2]))
        nominal = self._grasp_point(s, self._stand_frame(stand, s), origin=s.goal)
        off = s.goal - s.obj_pos
        here = s.tcp + off  # where the gripper must go for the held object to reach the goal
        if nominal is None or not self._in_zone(s, stand, here):
            return self._approach(s, stand, nominal if nominal is not None else here, GRIPPER_CLOSE)
        e_xy, h = float(np.linalg.norm(off[:2])), float(-off[2])
        frame = s.frame
        if e_xy < 0.02 and h < DROP + 0.008:
            return Decision("release", self._ik(frame, s.tcp), self._release(s))
        if e_xy < 0.012 or (e_xy < 0.04 and h < PRE - 0.02):
            z = s.tcp[2] + max(DROP - h, -0.025)
            xy = here[:2] + CARTESIAN_GAIN * off[:2]
            return Decision("lower", self._ik(frame, np.array([*xy, z])), GRIPPER_CLOSE)
        rise = s.tcp[2] + PRE - h
        if h < 0.7 * PRE:
            return Decision("rise", self._ik(frame, np.array([*s.tcp[:2], rise])), GRIPPER_CLOSE)
        return Decision(
            "preplace", self._hold(frame, np.array([*here[:2], rise]), s), GRIPPER_CLOSE
        )

    @staticmethod
    def _release(s: Snapshot) -> float:
        return gripper_action(release_opening(s.obj, s.objects))

    def _retreat(self, s: Snapshot) -> Decision:
        """Released at the goal: open a little, rise straight up out of the way, then rest."""
        if s.finger < release_opening(s.obj, s.objects) - 0.003:
            return Decision("open", self._ik(s.frame, s.tcp), self._release(s))
        # Fingertips reach 3.1 cm below the gripper origin: clear the object's top by 2 cm,
        # rising straight up over the grasp spot (drifting sideways, a finger hooks the bowl).
        top = s.goal[2] + (s.objects.apple.radius if s.obj == "apple" else s.objects.bowl.height)
        if s.tcp[2] < top + 0.05 and np.linalg.norm(s.tcp[:2] - s.goal[:2]) < 0.25:
            spot = self._grasp_point(s, s.frame)
            xy = s.tcp[:2] if spot is None else spot[:2]
            up = np.array([*xy, s.tcp[2] + 0.04])
            return Decision("withdraw", self._hold(s.frame, up, s), self._release(s))
        return Decision("rest", ARM_REST, self._release(s))
