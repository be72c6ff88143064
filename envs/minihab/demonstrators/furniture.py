"""Feedback demonstrators for Open Fridge, Open Drawer and Close Drawer: a Snapshot -> 11-D action.

As for Pick and Place (:mod:`.skills`), each step's phase is read off the state: the joint
position, whether the fingers are closed on the handle, where the gripper is relative to it and
whether the base stands where the handle can be reached. So the policy labels any state (DAgger).

1. *Reach*: drive to the stand pose for the joint's current position (:meth:`DrawerSpec.stand` /
   :meth:`DoorSpec.stand`), backing out first where the base starts nearer the fixture than that,
   the arm pre-shaped in the standing frame (at rest while nearer) and the torso at the grip's
   height; then come in on the bar along the grip's approach axis and close the fingers.
2. *Move*: holding the handle, the base tracks the stand pose of a joint position a little ahead
   of the current one (:func:`~.nav.track_pose`) and the arm the handle position there.
   For the drawer the base backs straight away from the counter (or drives in to close it); for
   the door, base and arm turn as one rigid body about the hinge: the base backs up along a circle
   while the arm keeps its joints.
3. *Let go*: past the goal, stop the base, open the fingers, back the gripper off the bar along
   its approach axis, and bring the arm to rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..furniture import CLOSE_FRAC, DoorSpec, DrawerSpec, furniture
from ..grasps import gripper_action
from ..layout import wrap_angle
from .arm import ARM_REST, GRIPPER_CLOSE, TORSO_REST, ArmTargets, Frame
from .core import (
    EMPTY,
    PRESHAPE_HEADING,
    ZONE,
    Decision,
    base_offset,
    lead_target,
    search_radius,
    standing,
)
from .nav import NavConfig, drive_to, track_pose
from .state import Snapshot

__all__ = ["FurniturePolicy", "Plan", "plan_for"]

_TIPS = 0.05  # the fingertips reach the bar when less than this is left to go along the approach
_LINED_UP = 0.015  # sideways error (m) with which the fingers pass the bar (2.4 cm clearance)
_AHEAD = 0.08  # m: a base this far ahead of its stand pose keeps the arm at rest
_ASIDE = 0.03  # m: this far to the side of the bar, the fingers back out before moving over
#: Unlike Pick/Place, the base may back up to its approach point: the start box lies in front of
#: the handle, often nearer to it than the stand pose, facing it.
_NAV = NavConfig(reverse=True)
_SEARCH = [0.0, *(d for k in range(1, 12) for d in (-0.02 * k, 0.02 * k))]
_BACK_OFF = 0.15  # normalized base speed backing up while the fingers leave the bar
_MAX_LAG = 0.12  # the arm stops leading the joint once the base lags this far (m, see _move)
_LEAD = 0.07  # s: the arm's target leads the joint by its rate times this (see _move)


@dataclass(frozen=True)
class Plan:
    """Joint targets and pace of one skill (radians or metres, per second).

    Attributes:
        goal: where the pull or push aims (a little beyond ``done``).
        done: past this (Open: above, Close: below), and slower than ``settled``, the hand lets
            go: a door let go while swinging would swing on against the open fingers.
        rate: the joint's top speed while moved; the base must keep up with it (the door's
            circle needs about 1.2 m of base travel per radian; Fetch drives at most 1 m/s).
        ramp: the speed falls off as ``ramp * distance to the goal`` near it.
        accel: the wanted speed exceeds the measured one by at most this: the base, slower to
            pick up speed than the arm, keeps up.
    """

    goal: float
    done: float
    rate: float
    ramp: float
    settled: float
    accel: float

    @property
    def sign(self) -> float:
        return 1.0 if self.goal > self.done else -1.0

    def past(self, q: float) -> bool:
        """Whether the joint is past ``done``."""
        return self.sign * (q - self.done) >= 0.0

    def clamp(self, q: float) -> float:
        """``q``, or the goal once past it."""
        return min(q, self.goal) if self.sign > 0 else max(q, self.goal)

    def speed(self, q: float, q_dot: float) -> float:
        """Signed joint rate wanted at ``q`` moving at ``q_dot``: full speed, picking up speed
        gradually and slowing down toward the goal."""
        top = min(self.rate, self.ramp * max(self.sign * (self.goal - q), 0.0))
        return self.sign * min(top, max(self.sign * q_dot, 0.0) + self.accel)


def plan_for(verb: str, spec: DrawerSpec | DoorSpec) -> Plan:
    """The targets for ``verb`` (``"open"``/``"close"``) on ``spec``, from its MS-HAB threshold."""
    lo, hi = spec.limits
    span = hi - lo
    if verb == "open":
        threshold = lo + spec.open_frac * span
        if isinstance(spec, DoorSpec):
            return Plan(threshold + 0.09 * span, threshold + 0.04 * span, 0.8, 4.0, 0.1, 0.3)
        return Plan(lo + 0.97 * span, threshold + 0.04 * span, 0.45, 4.0, 0.05, 0.12)
    if verb == "close":
        # Push a little past the stop: the joint limit takes the rest.
        return Plan(lo - 0.02 * span, lo + 0.5 * CLOSE_FRAC * span, 0.45, 4.0, 0.05, 0.12)
    raise ValueError(f"furniture demonstrators are for 'open' or 'close', got {verb!r}")


@dataclass(frozen=True)
class _Handle:
    """The bar at the current state: grasp point, axes (world) and the gripper's error there.

    ``a`` is the approach axis (into the face, pitched down), ``b`` the bar's direction and ``c``
    the closing direction across it; ``e`` the gripper origin minus the grasp point.
    """

    point: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    e: np.ndarray

    @property
    def depth(self) -> float:
        """How far the gripper still has to go along the approach axis (negative: past it)."""
        return float(-self.e @ self.a)

    @property
    def across(self) -> float:
        return float(self.e @ self.c)

    @property
    def along(self) -> float:
        return float(self.e @ self.b)


def _approach_axis(spec: DrawerSpec | DoorSpec, q: float) -> np.ndarray:
    inward = -spec.pull_direction(q)
    p = spec.grip.pitch
    return np.array([math.cos(p) * inward[0], math.cos(p) * inward[1], -math.sin(p)])


def _torso(spec: DrawerSpec | DoorSpec) -> float:
    """The torso height the grip works at."""
    return TORSO_REST if spec.grip.torso is None else spec.grip.torso


def _fine(
    phase: str,
    arm: np.ndarray,
    gripper: float,
    spec: DrawerSpec | DoorSpec,
    base: tuple[float, float] = (0.0, 0.0),
) -> Decision:
    """A decision near the handle: the arm joints move in step (straight Cartesian moves), the
    torso at the grip's height."""
    return Decision(phase, arm, gripper, base, coordinated=True, torso=_torso(spec))


def _lag(
    base: np.ndarray, here: np.ndarray, spec: DrawerSpec | DoorSpec, q: float, plan: Plan
) -> float:
    """How far (m) the base trails the stand pose of joint position ``q`` along its path."""
    ahead = spec.stand(q + plan.sign * 1e-3)
    direction = ahead[:2] - here[:2]
    direction = direction / max(float(np.linalg.norm(direction)), 1e-9)
    return max(float((here[:2] - base[:2]) @ direction), 0.0)


def _stand_rate(spec: DrawerSpec | DoorSpec, q: float, q_dot: float) -> tuple[float, float]:
    """``(forward m/s, yaw rad/s)`` of the stand pose while the joint moves at ``q_dot``."""
    eps = 1e-3
    a, b = spec.stand(q), spec.stand(q + eps)
    heading = np.array([math.cos(a[2]), math.sin(a[2])])
    forward = float((b[:2] - a[:2]) @ heading) / eps
    return forward * q_dot, float(wrap_angle(b[2] - a[2])) / eps * q_dot


def _handle(s: Snapshot, spec: DrawerSpec | DoorSpec) -> _Handle:
    a = _approach_axis(spec, s.joint)
    b = spec.bar_axis(s.joint)
    c = np.cross(a, b)
    return _Handle(s.obj_pos, a, b, c / np.linalg.norm(c), s.tcp - s.obj_pos)


class FurniturePolicy:
    """The Open/Close demonstrators over one :class:`ArmTargets` (shared IK).

    ``policy(snapshot)`` returns the action; :meth:`decide` also names the phase.
    """

    def __init__(self, arm: ArmTargets | None = None) -> None:
        self.arm = arm or ArmTargets()

    def __call__(self, s: Snapshot) -> np.ndarray:
        return self.decide(s).action(s)

    def decide(self, s: Snapshot) -> Decision:
        spec = furniture(s.obj)
        plan = plan_for(s.verb, spec)
        h = _handle(s, spec)
        holding = self._holding(s, spec, h)
        if plan.past(s.joint) and (not holding or abs(s.joint_vel) < plan.settled):
            return self._let_go(s, spec, h)
        if holding:
            return self._move(s, spec, plan, h)
        return self._reach(s, spec, h)

    # -- geometry ---------------------------------------------------------------------------
    def _ik(self, frame: Frame, point: np.ndarray, spec: DrawerSpec | DoorSpec) -> np.ndarray:
        """Joints putting the gripper origin at ``point`` (world) along the grip's approach; out
        of reach, the nearest reachable point on the same radius from the shoulder."""
        local = frame.to_local(np.asarray(point, dtype=np.float64))
        g = spec.grip

        def solve(xy: np.ndarray) -> np.ndarray | None:
            sol = self.arm.ik.solve(np.array([*xy, local[2]]), _torso(spec), g.roll, g.pitch)
            return None if sol is None else sol.q

        return search_radius(np.array([self.arm.ik.geo.pan_x, 0.0]), local[:2], _SEARCH, solve)

    def _hold(self, frame: Frame, point: np.ndarray, s: Snapshot, spec) -> np.ndarray:
        """As :meth:`_ik`, with the target led by the remaining Cartesian error (arm sag)."""
        return self._ik(frame, lead_target(point, s.tcp), spec)

    @staticmethod
    def _holding(s: Snapshot, spec: DrawerSpec | DoorSpec, h: _Handle) -> bool:
        """Fingers closed on the bar (or the env's contact test says so)."""
        closed = EMPTY < s.finger < spec.handle.radius + 0.006
        on_bar = abs(h.across) < 0.03 and abs(h.depth) < 0.035
        return bool(s.held or (closed and on_bar and abs(h.along) < spec.handle.half_length))

    # -- phases -----------------------------------------------------------------------------
    def _reach(self, s: Snapshot, spec: DrawerSpec | DoorSpec, h: _Handle) -> Decision:
        stand = spec.stand(s.joint)
        open_ = gripper_action(spec.grip.opening)
        pre = h.point - spec.grip.pre * h.a
        if not self._in_zone(s, stand, h):
            nav = drive_to(s.base, stand, _NAV)
            turning = abs(nav.heading_error) > PRESHAPE_HEADING and nav.distance > 0.6
            # Nearer the fixture than the stand pose (backing out), an arm pre-shaped in the
            # standing frame would reach past the handle, into the door or the counter.
            ahead = float((s.base[:2] - stand[:2]) @ [math.cos(stand[2]), math.sin(stand[2])])
            if turning or ahead > _AHEAD:
                return Decision("turn", ARM_REST, open_, (nav.forward, nav.yaw))
            frame = Frame(np.array([stand[0], stand[1], s.base_z]), float(stand[2]))
            arm_q = self._ik(frame, pre, spec)
            return Decision("drive", arm_q, open_, (nav.forward, nav.yaw), torso=_torso(spec))
        return self._grasp(s, spec, h, pre, open_)

    @staticmethod
    def _in_zone(s: Snapshot, stand: np.ndarray, h: _Handle) -> bool:
        """Base at the stand pose, or close to it with the gripper already near the bar."""
        along, lateral, yaw, rel = base_offset(s, stand)
        if standing(along, lateral, yaw):
            return True
        engaged = np.linalg.norm(h.e) < 0.15
        return bool(np.linalg.norm(rel) < ZONE and yaw < ZONE and engaged)

    def _grasp(
        self, s: Snapshot, spec: DrawerSpec | DoorSpec, h: _Handle, pre: np.ndarray, open_: float
    ) -> Decision:
        """Base standing: line up on the approach axis, come in along it, close on the bar.

        The fingertips reach the bar once less than :data:`_TIPS` is left to go: the gripper goes
        deeper only when lined up (:data:`_LINED_UP`), and backs out to there when it is not.
        """
        frame = s.frame
        if s.finger < spec.grip.opening - 0.01:  # closing, or closed on nothing
            if s.finger > EMPTY and abs(h.across) < 0.025 and abs(h.depth) < 0.025:
                return _fine("close", self._hold(frame, h.point, s, spec), GRIPPER_CLOSE, spec)
            return _fine(
                "reopen", self._hold(frame, self._clear(s, spec, h, pre), s, spec), open_, spec
            )
        on_bar = abs(h.along) < spec.handle.half_length - 0.04 and h.depth > -0.02
        if not (on_bar and abs(h.across) < 0.04):
            return _fine(
                "pregrasp", self._ik(frame, self._clear(s, spec, h, pre), spec), open_, spec
            )
        if abs(h.across) < _LINED_UP and abs(h.depth) < 0.012:
            return _fine("close", self._hold(frame, h.point, s, spec), GRIPPER_CLOSE, spec)
        # A point on the approach line a few centimetres further in, but no deeper than where the
        # fingertips reach the bar until the sideways error is small: a smooth law (no switching
        # between targets, which the lagging arm would turn into a sideways wobble).
        misaligned = float(np.clip((abs(h.across) - 0.006) / (_LINED_UP - 0.006), 0.0, 1.0))
        depth = max(h.depth - 0.04, misaligned * (_TIPS + 0.015))
        phase = "advance" if misaligned < 1.0 else "line up"
        return _fine(phase, self._ik(frame, h.point - depth * h.a, spec), open_, spec)

    @staticmethod
    def _clear(s: Snapshot, spec: DrawerSpec | DoorSpec, h: _Handle, pre: np.ndarray) -> np.ndarray:
        """Where the gripper goes to reach the pre-grasp ``pre`` without sweeping a finger across
        the bar: with the fingertips already as deep as the bar and off to its side (the base
        stopped a little turned, say), straight back out along the approach axis first."""
        if h.depth < spec.grip.pre - 0.025 and abs(h.across) > _ASIDE:
            return h.point - spec.grip.pre * h.a + h.across * h.c + h.along * h.b
        return pre

    def _move(self, s: Snapshot, spec: DrawerSpec | DoorSpec, plan: Plan, h: _Handle) -> Decision:
        """Holding: the arm leads the handle along the joint; the base moves with it.

        Next to what the drawer or door resists the arm is stiff, so the handle goes where the
        arm's target goes: a target ``rate * _LEAD`` ahead along the joint moves the joint at
        about ``rate``. The base tracks the stand pose of the joint's current position, with the
        stand pose's own motion at that rate fed forward (for the door: backing up along a circle
        about the hinge, turning with the door), so the arm keeps its joints within reach. When
        the base falls behind anyway, the arm waits for it.
        """
        # Past the goal the base stops where the goal has it stand: chasing the stand pose of a
        # joint it drags along itself, it would drag the door on to its stop.
        here = spec.stand(plan.clamp(s.joint))
        rate = plan.speed(s.joint, s.joint_vel)
        lag = _lag(s.base, here, spec, s.joint, plan)
        wait = float(np.clip(1.0 - max(lag - _MAX_LAG / 2, 0.0) / (_MAX_LAG / 2), 0.0, 1.0))
        # Keep the hand where it holds the bar along its length; lead only the handle's motion.
        target = spec.handle_at(s.joint + rate * wait * _LEAD) + h.along * h.b
        arm_q = self._ik(s.frame, target, spec)
        base = track_pose(s.base, here, _stand_rate(spec, s.joint, rate))
        phase = "pull" if plan.sign > 0 else "push"
        return _fine(phase, arm_q, GRIPPER_CLOSE, spec, base)

    def _let_go(self, s: Snapshot, spec: DrawerSpec | DoorSpec, h: _Handle) -> Decision:
        """Past the goal: base still; open, back off along the approach axis, then rest."""
        open_ = gripper_action(spec.grip.opening)
        frame = s.frame
        near = abs(h.across) < 0.05 and -0.05 < h.depth < _TIPS - 0.01
        if near and s.finger < spec.grip.opening - 0.012:
            return _fine("release", self._ik(frame, s.tcp, spec), open_, spec)
        if near:
            # Fingertips still around the bar: back straight out along the approach axis. The
            # base backs up slowly meanwhile: the arm alone may lack the reach (the fridge's
            # high grasp leaves it 0.84 to 1.04 m), and the target, a fixed point in the world,
            # has the arm make up for where the base's heading takes the gripper.
            back = h.point - (_TIPS + 0.025) * h.a + h.across * h.c + h.along * h.b
            return _fine("withdraw", self._ik(frame, back, spec), open_, spec, (-_BACK_OFF, 0.0))
        return Decision("rest", ARM_REST, open_)
