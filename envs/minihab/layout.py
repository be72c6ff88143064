"""The MiniHAB kitchen as data: room, fixtures, and where things and the robot may go.

Everything here is plain numpy (no simulator), so the scene builder, the episode sampler and the
demonstrators share one description of the room. World frame: z up, metres, yaw about +z.

Layout (top view, +y north)::

    y=2.8  ---------------------- north wall ----------------------
           [  fridge  ]   [   counter (top 0.90 m, a drawer)   ]
    y=2.1                   front edge, reached from the south
                               free floor (the robot drives here)
    y=-0.2               [ dining table (top 0.75 m) ]   reached from north and south
    y=-1.0
                               free floor
    y=-3.0 ---------------------- south wall ----------------------

The fridge stands in the slot west of the counter, its door facing south; the counter body holds
a drawer (both articulated, see :mod:`.furniture`). The counter's access side is its front.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "APPROACH_BACKOFF",
    "COUNTER",
    "FIXTURES",
    "FRIDGE_SLOT",
    "MIN_STANDOFF",
    "NOMINAL_REACH",
    "OBSTACLES",
    "ROOM",
    "TABLE",
    "Fixture",
    "Placement",
    "approach_point",
    "fixture_under",
    "in_room",
    "nearest_access",
    "path_is_clear",
    "stand_pose",
    "wrap_angle",
]

#: Room interior (x_min, x_max, y_min, y_max); walls stand just outside it.
ROOM: tuple[float, float, float, float] = (-3.2, 3.2, -3.0, 2.8)
#: Horizontal distance from the base centre to a grasp point the arm reaches comfortably.
NOMINAL_REACH = 0.58
#: Closest the base centre may stand to a fixture edge (Fetch's base is about 0.29 m in radius).
MIN_STANDOFF = 0.36
#: The base reaches the stand pose along a straight corridor this long (arm pre-shaped).
APPROACH_BACKOFF = 0.35

# Sides of a fixture: the outward normal of each edge of its rectangle.
_SIDES: dict[str, tuple[float, float]] = {
    "+x": (1.0, 0.0),
    "-x": (-1.0, 0.0),
    "+y": (0.0, 1.0),
    "-y": (0.0, -1.0),
}


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class Fixture:
    """A static piece of furniture with a flat, rectangular top.

    Attributes:
        name: actor name.
        center: footprint centre ``(x, y)``.
        size: footprint extents ``(sx, sy)``.
        height: height of the top surface.
        access: sides (``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``) the robot may stand at to reach the top.
    """

    name: str
    center: tuple[float, float]
    size: tuple[float, float]
    height: float
    access: tuple[str, ...]

    def rect(self, inflate: float = 0.0) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the footprint grown by ``inflate`` on every side."""
        cx, cy = self.center
        hx, hy = self.size[0] / 2 + inflate, self.size[1] / 2 + inflate
        return cx - hx, cx + hx, cy - hy, cy + hy

    def contains(self, xy: np.ndarray, inflate: float = 0.0) -> bool:
        x0, x1, y0, y1 = self.rect(inflate)
        return bool(x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1)

    def edge(self, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Edge ``side``: its midpoint ``(2,)``, inward normal ``(2,)``, tangent ``(2,)``, half length."""
        if side not in _SIDES:
            raise KeyError(
                f"fixture {self.name!r}: unknown side {side!r}; expected one of {list(_SIDES)}"
            )
        out = np.array(_SIDES[side])
        half = np.array(self.size) / 2
        mid = np.array(self.center) + out * half
        tangent = np.array([-out[1], out[0]])
        return mid, -out, tangent, float(abs(tangent @ half))

    def point(self, side: str, lateral: float, depth: float) -> np.ndarray:
        """The point ``depth`` metres in from edge ``side``, ``lateral`` along it from its midpoint."""
        mid, inward, tangent, _ = self.edge(side)
        return mid + inward * depth + tangent * lateral


@dataclass(frozen=True)
class Placement:
    """Where an object stands: on ``fixture``, reached from ``side``; ``xy`` in the world frame."""

    fixture: Fixture
    side: str
    xy: np.ndarray


COUNTER = Fixture("counter", center=(0.3, 2.45), size=(2.4, 0.7), height=0.90, access=("-y",))
TABLE = Fixture(
    "dining_table", center=(0.2, -0.6), size=(1.4, 0.8), height=0.75, access=("+y", "-y")
)
#: The fridge's footprint (west of the counter, door facing south; see :mod:`.furniture`).
FRIDGE_SLOT = Fixture(
    "fridge_slot", center=(-1.65, 2.4), size=(0.8, 0.8), height=1.7, access=("-y",)
)
FIXTURES: tuple[Fixture, ...] = (COUNTER, TABLE)
#: What the base must keep clear of (fixtures and the fridge).
OBSTACLES: tuple[Fixture, ...] = (COUNTER, TABLE, FRIDGE_SLOT)


def fixture_under(xy: np.ndarray, z: float, tol: float = 0.25) -> Fixture | None:
    """The fixture whose top is under ``xy`` at a height within ``tol`` below ``z``, if any.

    ``z`` may lie up to 2 cm below the top (resting contacts penetrate slightly).
    """
    for f in FIXTURES:
        if f.contains(xy) and -0.02 <= z - f.height <= tol:
            return f
    return None


def nearest_access(fixture: Fixture, xy: np.ndarray) -> str:
    """The access side of ``fixture`` closest to ``xy``."""
    best, best_d = fixture.access[0], np.inf
    for side in fixture.access:
        mid, inward, _, _ = fixture.edge(side)
        depth = float((np.asarray(xy) - mid) @ inward)
        if depth < best_d:
            best, best_d = side, depth
    return best


def stand_pose(target_xy: np.ndarray, fixture: Fixture, side: str) -> np.ndarray:
    """Base pose ``(x, y, yaw)`` that faces edge ``side`` squarely with ``target_xy`` straight ahead.

    The target ends up :data:`NOMINAL_REACH` ahead of the base centre, or further when it lies so
    deep on the top that the base would otherwise come closer than :data:`MIN_STANDOFF` to the edge.
    """
    mid, inward, _, _ = fixture.edge(side)
    target_xy = np.asarray(target_xy, dtype=np.float64)
    depth = float((target_xy - mid) @ inward)
    back = max(NOMINAL_REACH, depth + MIN_STANDOFF)
    xy = target_xy - inward * back
    return np.array([xy[0], xy[1], float(np.arctan2(inward[1], inward[0]))])


def approach_point(stand: np.ndarray, backoff: float = APPROACH_BACKOFF) -> np.ndarray:
    """Start ``(x, y)`` of the straight corridor that ends at ``stand``."""
    heading = np.array([np.cos(stand[2]), np.sin(stand[2])])
    return stand[:2] - heading * backoff


def in_room(xy: np.ndarray, margin: float) -> bool:
    x0, x1, y0, y1 = ROOM
    return bool(x0 + margin <= xy[0] <= x1 - margin and y0 + margin <= xy[1] <= y1 - margin)


def path_is_clear(
    a: np.ndarray,
    b: np.ndarray,
    clearance: float,
    step: float = 0.05,
    extra: tuple[Fixture, ...] = (),
) -> bool:
    """Whether the straight segment ``a -> b`` stays ``clearance`` away from every obstacle and wall
    (:data:`OBSTACLES` plus ``extra``, e.g. an open drawer)."""
    n = max(2, int(np.ceil(np.linalg.norm(np.asarray(b) - np.asarray(a)) / step)) + 1)
    for s in np.linspace(0.0, 1.0, n):
        p = (1 - s) * np.asarray(a) + s * np.asarray(b)
        if not in_room(p, clearance) or any(f.contains(p, clearance) for f in OBSTACLES + extra):
            return False
    return True
