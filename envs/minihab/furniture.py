"""The articulated furniture of MiniHAB as data: the counter's drawer and the fridge door.

Plain numpy (no simulator): :mod:`.scene_furniture` builds the articulations from these specs,
:mod:`.episode` samples start poses around them and the demonstrators plan with the same numbers.

Both joints are 0 when closed and open toward the room (-y). Each link frame coincides with the
world frame when closed, so a point ``p`` given here in world coordinates of the closed piece sits,
at joint position ``q``, at :meth:`DrawerSpec.at` / :meth:`DoorSpec.at` ``(p, q)``.

- Drawer: one drawer in the counter's front (prismatic, pulled along -y), a horizontal bar handle
  on two standoffs. Open: beyond 90% of its travel; closed: below 1% (MS-HAB's thresholds).
- Fridge: a box in the reserved slot west of the counter, its door hinged on its east edge
  (revolute about +z: the free west edge swings south), a vertical bar handle near the free edge.
  Open: beyond 75% of its range (MS-HAB's fridge threshold).

Joint friction and damping make both behave like furniture: they move when pulled and come to
rest within a few control steps when let go, instead of coasting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .layout import COUNTER, FRIDGE_SLOT, wrap_angle

__all__ = [
    "CLOSE_FRAC",
    "DRAWER",
    "FRIDGE",
    "PAN_AXIS_X",
    "DoorSpec",
    "DrawerSpec",
    "Grip",
    "HandleSpec",
    "furniture",
]

#: MS-HAB: a closed articulation is below this fraction of its joint range.
CLOSE_FRAC = 0.01
#: Fetch's shoulder pan axis sits this far ahead of the base centre (URDF; a test pins it).
PAN_AXIS_X = 0.03265


@dataclass(frozen=True)
class HandleSpec:
    """A round bar on two standoffs: ``radius``, half length, and how far its axis stands off the
    face it is mounted on (fingertips reach 3.1 cm past the pad centre: keep it larger)."""

    radius: float = 0.011
    half_length: float = 0.14
    standoff: float = 0.07


@dataclass(frozen=True)
class Grip:
    """How the demonstrators hold a handle (see :mod:`.demonstrators.furniture`).

    Attributes:
        reach: horizontal distance from the shoulder pan axis to the grasp point.
        pitch: the approach axis' angle below the horizontal. As steep as the handle allows,
            because the wrist then stays nearer its resting flex: returning the arm to rest, on
            the critical path after the pull, takes 40 to 50 steps instead of 90 for a
            horizontal approach.
        roll: wrist roll; the closing axis must cross the bar.
        opening: finger target (m, each) when open around the bar.
        pre: the pre-grasp stands this far back from the bar along the approach axis.
        torso: torso height (m) while reaching and holding; ``None``: the resting height. The
            torso moves about 4 cm per step, five times faster than the arm's joints turn, so
            setting it is nearly free where it brings the arm's joints nearer rest.
    """

    reach: float
    pitch: float
    roll: float
    opening: float
    pre: float = 0.10
    torso: float | None = None


@dataclass(frozen=True)
class DrawerSpec:
    """A drawer in the counter front.

    Attributes:
        center_x: drawer centre (world x).
        front_y: outer face of the closed drawer front (world y); the counter body's face is 2 cm
            behind it.
        z: bottom and top of the front panel.
        half_width: half the front panel's width (along x).
        depth: depth of the drawer box behind its front.
        travel: joint range ``[0, travel]`` metres.
        handle_z: height of the handle bar's axis.
    """

    center_x: float = 0.7
    front_y: float = COUNTER.rect()[2] - 0.005
    z: tuple[float, float] = (0.64, 0.845)
    half_width: float = 0.25
    depth: float = 0.46
    travel: float = 0.40
    handle_z: float = 0.75
    handle: HandleSpec = HandleSpec()
    # Nearly top-down, the gripper leaning back off the counter top's edge; closing axis in the
    # arm's plane (roll pi/2) across the horizontal bar; the fingers open only 3.5 cm each so the
    # back one stays off the drawer front.
    grip: Grip = Grip(reach=0.75, pitch=1.35, roll=math.pi / 2, opening=0.035)
    damping: float = 30.0  # N s / m
    friction: float = 0.05
    density: float = 400.0
    open_frac: float = 0.9
    name: str = "drawer"

    @property
    def limits(self) -> tuple[float, float]:
        return 0.0, self.travel

    @property
    def handle_closed(self) -> np.ndarray:
        """Centre of the handle bar when closed (world) ``(3,)``."""
        return np.array([self.center_x, self.front_y - self.handle.standoff, self.handle_z])

    def at(self, p: np.ndarray, q: float) -> np.ndarray:
        """World position of the drawer point ``p`` (given closed) at opening ``q``."""
        return np.asarray(p, dtype=np.float64) + np.array([0.0, -float(q), 0.0])

    def handle_at(self, q: float) -> np.ndarray:
        """Handle centre at opening ``q`` ``(3,)``."""
        return self.at(self.handle_closed, q)

    def pull_direction(self, q: float) -> np.ndarray:
        """Unit horizontal direction a pull on the handle opens the drawer in ``(3,)``."""
        return np.array([0.0, -1.0, 0.0])

    def stand(self, q: float) -> np.ndarray:
        """Base pose ``(x, y, yaw)`` holding the handle at opening ``q``: square to the counter,
        the handle straight ahead at the grip's reach from the shoulder."""
        h = self.handle_at(q)
        return np.array([h[0], h[1] - self.grip.reach - PAN_AXIS_X, math.pi / 2])

    def bar_axis(self, q: float) -> np.ndarray:
        """Direction of the handle bar ``(3,)``."""
        return np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True)
class DoorSpec:
    """The fridge: body in ``FRIDGE_SLOT``, a door hinged on its east edge.

    Attributes:
        hinge: ``(x, y)`` of the hinge axis (the door's outer face, east edge).
        width, thickness: door panel extents; the closed door's outer face is at ``hinge[1]``.
        z: bottom and top of the door.
        range: joint range ``[0, range]`` radians.
        handle_offset: distance from the hinge axis to the handle bar (along the door).
        handle_z: height of the upright bar's centre, where the demonstrators hold it.
    """

    hinge: tuple[float, float] = (FRIDGE_SLOT.rect()[1], FRIDGE_SLOT.rect()[2])
    width: float = FRIDGE_SLOT.size[0]
    thickness: float = 0.05
    z: tuple[float, float] = (0.04, 1.68)
    range: float = 1.5
    handle_offset: float = 0.65
    handle_z: float = 1.3
    handle: HandleSpec = HandleSpec(radius=0.012, half_length=0.24, standoff=0.055)
    # Roll 0: the closing axis is horizontal, across the upright bar. An upright bar continues
    # above the grasp point, toward the palm (its face 3.2 cm behind the pad centre, 4 cm either
    # side of it): the bar passes above the palm up to a pitch of about 0.5 rad; 0.45 leaves
    # 1.4 cm. The wrist flex, the joint furthest from rest, follows the pitch; lowering the torso
    # to 0.3 m raises the forearm toward the handle and bends the wrist further still: 1.44 rad
    # from rest (return to rest about 35 steps) instead of 2.0 rad (50 steps) with pitch 0.28 at
    # the resting torso. The arm then reaches 0.85 to 0.98 m, so the pre-grasp is close (the open
    # fingers leave 3.8 cm).
    grip: Grip = Grip(reach=0.91, pitch=0.45, roll=0.0, opening=0.05, pre=0.07, torso=0.3)
    height: float = FRIDGE_SLOT.height
    damping: float = 6.0  # N m s / rad
    friction: float = 0.05
    density: float = 150.0
    open_frac: float = 0.75
    name: str = "fridge"

    @property
    def limits(self) -> tuple[float, float]:
        return 0.0, self.range

    @property
    def handle_closed(self) -> np.ndarray:
        """Centre of the handle bar (the grasp point) when closed (world) ``(3,)``."""
        hx, hy = self.hinge
        return np.array([hx - self.handle_offset, hy - self.handle.standoff, self.handle_z])

    def at(self, p: np.ndarray, q: float) -> np.ndarray:
        """World position of the door point ``p`` (given closed) at angle ``q``."""
        p = np.asarray(p, dtype=np.float64)
        c, s = math.cos(q), math.sin(q)
        dx, dy = p[0] - self.hinge[0], p[1] - self.hinge[1]
        return np.array([self.hinge[0] + c * dx - s * dy, self.hinge[1] + s * dx + c * dy, p[2]])

    def handle_at(self, q: float) -> np.ndarray:
        """Handle grasp point at angle ``q`` ``(3,)``."""
        return self.at(self.handle_closed, q)

    def pull_direction(self, q: float) -> np.ndarray:
        """The door's outward normal at angle ``q`` (where the handle moves as it opens) ``(3,)``."""
        return np.array([math.sin(q), -math.cos(q), 0.0])

    def stand(self, q: float) -> np.ndarray:
        """Base pose ``(x, y, yaw)`` holding the handle at angle ``q``.

        The shoulder pan axis lies on the door's normal through the handle, the grip's reach out
        (the gripper then points straight into the door), and the base heads perpendicular to the
        line from the hinge: a base that only drives and turns can then follow the door as one
        rigid body turning about the hinge axis, backing up along a circle while the arm keeps its
        joints. The pose at ``q`` is the closed one turned by ``q`` about the hinge.
        """
        hinge = np.array(self.hinge)
        pan = self.handle_closed[:2] + self.grip.reach * self.pull_direction(0.0)[:2]
        w = pan - hinge
        rho = float(np.linalg.norm(w))
        # u . w = PAN_AXIS_X puts the base centre (PAN_AXIS_X behind the pan axis along u) on the
        # perpendicular through the hinge; of the two headings, the one facing the handle.
        beta = math.asin(PAN_AXIS_X / rho)
        w_hat = w / rho
        u = math.cos(beta) * np.array([w_hat[1], -w_hat[0]]) + math.sin(beta) * w_hat
        base = self.at(np.array([*(pan - PAN_AXIS_X * u), 0.0]), q)
        return np.array([base[0], base[1], float(wrap_angle(math.atan2(u[1], u[0]) + q))])

    def bar_axis(self, q: float) -> np.ndarray:
        """Direction of the handle bar ``(3,)`` (upright)."""
        return np.array([0.0, 0.0, 1.0])


DRAWER = DrawerSpec()
FRIDGE = DoorSpec()


def furniture(name: str) -> DrawerSpec | DoorSpec:
    """The spec of ``"drawer"`` or ``"fridge"``."""
    specs = {DRAWER.name: DRAWER, FRIDGE.name: FRIDGE}
    try:
        return specs[name]
    except KeyError:
        raise KeyError(
            f"no articulated furniture {name!r}; expected one of {sorted(specs)}"
        ) from None
