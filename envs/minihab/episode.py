"""Per-episode layout of MiniHAB: where the objects stand and where the robot starts.

:func:`sample_layout` is a pure function of a numpy generator (seeded from the episode seed by
the env), so ``reset(seed=s)`` rebuilds exactly the same episode. Guarantees it gives the
demonstrators:

- the target (Pick: the object on the counter; Place: the goal on the dining table) lies
  ``TARGET_DEPTH`` in from an accessible edge, where the arm reaches it from the stand pose;
- no other object stands within ``KEEP_OUT`` of the target or in the corridor the gripper sweeps
  from the edge to it;
- the robot starts as MS-HAB's spawn generator places it (``mshab/utils/gen/gen_spawn_positions.py``):
  Pick/Place anywhere within :data:`START_RADIUS` of the target (uniform over the free floor),
  Open/Close in a box in front of the handle (:data:`FURNITURE_START_BOX`), facing the target up to
  a clipped Gaussian heading error, the arm's joints jittered about rest (:data:`ARM_NOISE`); on top
  of MS-HAB's collision-free test, its footprint keeps clear of furniture and walls and a straight
  drive to the approach corridor is clear (what the scripted demonstrators need to navigate).

Open/Close skills (:func:`sample_furniture_layout`): the target is the handle of the drawer or the
fridge door, the objects are scenery on the counter and table, and Close Drawer starts with the
drawer open (90 to 100% of its travel, as MS-HAB; the open drawer is an obstacle for the start and
the path).

``docs/minihab.md`` compares this initial-state distribution with MS-HAB's, skill by skill.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .furniture import DRAWER, FRIDGE, furniture
from .layout import (
    COUNTER,
    FIXTURES,
    FRIDGE_SLOT,
    OBSTACLES,
    ROOM,
    TABLE,
    Fixture,
    Placement,
    approach_point,
    in_room,
    path_is_clear,
    stand_pose,
    wrap_angle,
)
from .objects import ObjectSet

__all__ = ["EpisodeLayout", "ObjectPose", "sample_furniture_layout", "sample_layout"]

#: How deep (metres from the accessible edge) a target's centre may lie.
TARGET_DEPTH = (0.11, 0.25)
#: Targets keep this far from the ends of their edge.
TARGET_END_MARGIN = 0.25
#: Nothing else stands this close (centre to centre, plus footprints) to the target.
KEEP_OUT = 0.22
#: Pick/Place robot start: within this distance (m) of the target, uniform over the free area
#: (MS-HAB's ``spawn_loc_radius``: navigable positions within 2 m of the object or goal).
START_RADIUS = 2.0
#: Open/Close robot start: a box in the handle's frame, ``(outward min, outward max, lateral
#: half width)`` in metres (MS-HAB's boxes: the kitchen-counter drawer from its handle link, the
#: fridge from its body's origin, here the centre of the fridge's footprint).
FURNITURE_START_BOX = {"drawer": (0.3, 1.5, 0.6), "fridge": (0.933, 1.833, 0.6)}
#: Heading at the start: facing the target plus ``clip(N(0, sigma), -limit, limit)`` rad (MS-HAB).
HEADING_NOISE = (0.25, 0.5)
#: Arm joints at the start: rest plus ``clip(N(0, sigma), -limit, limit)`` rad on the shoulder pan
#: and shoulder lift ... wrist roll (MS-HAB's ``robot_init_qpos_noise`` 0.2, sigma half of it).
ARM_NOISE = (0.1, 0.2)
#: Indices of those joints in Fetch's 15-D qpos ``[x, y, yaw, torso, head pan, shoulder pan, head
#: tilt, shoulder lift, upperarm roll, elbow, forearm roll, wrist flex, wrist roll, fingers 2]``.
ARM_NOISE_JOINTS = (5, 7, 8, 9, 10, 11, 12)
#: Clearances of the start footprint (base radius 0.29 m plus a margin) and of the straight path.
START_CLEARANCE = 0.4
PATH_CLEARANCE = 0.42
#: The arm at rest (and a held object) reaches this far ahead of the base centre; turning in place
#: sweeps that circle at about 1.2 m height, above every fixture top but not clear of walls.
ARM_SWEEP = 0.72
#: Close Drawer starts with the drawer open this fraction of its travel (MS-HAB: 90% and more).
CLOSE_START_OPEN = (0.9, 1.0)
_MAX_TRIES = 500


@dataclass(frozen=True)
class ObjectPose:
    """An object's origin ``xyz`` (world) and yaw."""

    xyz: np.ndarray
    yaw: float


@dataclass
class EpisodeLayout:
    """Everything one episode's initial state depends on besides object sizes and colours.

    Attributes:
        robot: base start ``(x, y, yaw)``.
        arm_noise: offsets from rest of the joints :data:`ARM_NOISE_JOINTS` at the start (rad).
        target: the Pick object's or Place goal's placement (Open/Close: the handle's).
        goal: Place only: goal position (where the held object's origin must end up), world frame.
        objects: poses of every object resting on furniture (the held object of Place is absent).
        joint: Open/Close: the initial joint position of the drawer or fridge door.
    """

    robot: np.ndarray
    target: Placement
    goal: np.ndarray | None
    objects: dict[str, ObjectPose] = field(default_factory=dict)
    joint: float = 0.0
    arm_noise: np.ndarray = field(default_factory=lambda: np.zeros(len(ARM_NOISE_JOINTS)))


def _sample_target(rng: np.random.Generator, fixture: Fixture) -> Placement:
    side = fixture.access[int(rng.integers(len(fixture.access)))]
    _, _, _, half = fixture.edge(side)
    lateral = rng.uniform(-half + TARGET_END_MARGIN, half - TARGET_END_MARGIN)
    return Placement(fixture, side, fixture.point(side, lateral, rng.uniform(*TARGET_DEPTH)))


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    s = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + s * ab)))


def _corridor(target: Placement) -> tuple[np.ndarray, np.ndarray]:
    """Segment from the target out over its edge: where the gripper and forearm pass."""
    mid, inward, _, _ = target.fixture.edge(target.side)
    depth = float((target.xy - mid) @ inward)
    return target.xy, target.xy - inward * (depth + 0.1)


def _free_spot(
    rng: np.random.Generator,
    footprint: float,
    placed: list[tuple[np.ndarray, float]],
    target: Placement,
) -> tuple[Fixture, np.ndarray] | None:
    a, b = _corridor(target)
    for _ in range(_MAX_TRIES):
        fixture = FIXTURES[int(rng.integers(len(FIXTURES)))]
        x0, x1, y0, y1 = fixture.rect(-(footprint + 0.06))
        xy = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        if np.linalg.norm(xy - target.xy) < KEEP_OUT + footprint:
            continue
        if _segment_distance(xy, a, b) < footprint + 0.12:
            continue
        if any(np.linalg.norm(xy - q) < footprint + r + 0.05 for q, r in placed):
            continue
        return fixture, xy
    return None


def _clipped_normal(rng: np.random.Generator, sigma: float, limit: float, size=None) -> Any:
    return np.clip(rng.normal(0.0, sigma, size), -limit, limit)


def _start_is_free(xy: np.ndarray, a: np.ndarray, extra: tuple[Fixture, ...]) -> bool:
    """Footprint clear of furniture and walls, the resting arm clear of the tall fridge, and a
    straight drive to the approach point ``a`` (the demonstrators' route) clear as well."""
    if not in_room(xy, ARM_SWEEP) or any(
        f.contains(xy, START_CLEARANCE) for f in OBSTACLES + extra
    ):
        return False
    if FRIDGE_SLOT.contains(xy, ARM_SWEEP):  # tall: the sweeping arm would hit it
        return False
    return path_is_clear(xy, a, PATH_CLEARANCE, extra=extra)


def _sample_start(
    rng: np.random.Generator,
    target_xy: np.ndarray,
    stand: np.ndarray,
    extra: tuple[Fixture, ...] = (),
    box: tuple[np.ndarray, np.ndarray, tuple[float, float, float]] | None = None,
) -> np.ndarray:
    """A free start facing ``target_xy`` (``extra``: obstacles besides the fixed ones).

    Without ``box``: uniform over the disk of radius :data:`START_RADIUS` around the target (the
    radius drawn as ``R sqrt(u)``: uniform over the area, as MS-HAB's uniform draw over navmesh
    vertices is). With ``box = (origin, outward, (min, max, half_width))``: uniform over that box
    in front of a handle. Then the heading faces the target up to :data:`HEADING_NOISE`.
    """
    a = approach_point(stand)
    for _ in range(_MAX_TRIES):
        if box is None:
            r, phi = START_RADIUS * np.sqrt(rng.uniform()), rng.uniform(-np.pi, np.pi)
            xy = target_xy + r * np.array([np.cos(phi), np.sin(phi)])
        else:
            origin, out, (d0, d1, half) = box
            side = np.array([-out[1], out[0]])
            xy = origin + out * rng.uniform(d0, d1) + side * rng.uniform(-half, half)
        if not _start_is_free(xy, a, extra):
            continue
        to_target = np.asarray(target_xy) - xy
        yaw = np.arctan2(to_target[1], to_target[0]) + _clipped_normal(rng, *HEADING_NOISE)
        return np.array([xy[0], xy[1], float(wrap_angle(yaw))])
    raise RuntimeError(
        f"no free robot start found for target {np.asarray(target_xy).tolist()} after "
        f"{_MAX_TRIES} tries (layout constants leave no room?)"
    )


def _arm_noise(rng: np.random.Generator) -> np.ndarray:
    return _clipped_normal(rng, *ARM_NOISE, size=len(ARM_NOISE_JOINTS))


def sample_layout(
    rng: np.random.Generator, verb: str, obj: str, objects: ObjectSet
) -> EpisodeLayout:
    """Sample one episode for skill ``verb`` (``"pick"``/``"place"``) of object ``obj``.

    Pick: ``obj`` stands on the counter. Place: ``obj`` is held; the goal is on the dining table
    (for the apple: inside the bowl, which stands there).
    """
    if verb not in ("pick", "place"):
        raise ValueError(f"verb must be 'pick' or 'place', got {verb!r}")
    specs = objects.all()
    if obj not in ("apple", "bowl"):
        raise ValueError(f"obj must be 'apple' or 'bowl', got {obj!r}")
    target = _sample_target(rng, COUNTER if verb == "pick" else TABLE)
    poses: dict[str, ObjectPose] = {}
    goal = None
    if verb == "pick":
        fixed = {obj: target.xy}
    elif obj == "apple":  # the apple goes into the bowl, which stands at the target
        fixed = {"bowl": target.xy}
        goal = np.array(
            [*target.xy, TABLE.height + objects.bowl.inner_floor + objects.apple.radius]
        )
    else:
        fixed = {}
        goal = np.array([*target.xy, TABLE.height + objects.bowl.bottom_offset])
    for name, xy in fixed.items():
        z = target.fixture.height + specs[name].bottom_offset
        poses[name] = ObjectPose(np.array([*xy, z]), float(rng.uniform(-np.pi, np.pi)))
    placed = [
        (target.xy, max(specs[n].footprint for n in fixed) if fixed else specs[obj].footprint)
    ]
    rest = {n: s for n, s in specs.items() if n not in poses and not (verb == "place" and n == obj)}
    _scatter(rng, rest, poses, placed, target)
    stand = stand_pose(target.xy, target.fixture, target.side)
    robot = _sample_start(rng, target.xy, stand)
    return EpisodeLayout(
        robot=robot,
        target=target,
        goal=goal,
        objects=poses,
        arm_noise=_arm_noise(rng),
    )


def _scenery(
    rng: np.random.Generator, objects: ObjectSet, target: Placement
) -> dict[str, ObjectPose]:
    """Every object on a free spot of the counter or table (Open/Close: nothing is manipulated)."""
    poses: dict[str, ObjectPose] = {}
    _scatter(rng, objects.all(), poses, [], target)
    return poses


def _scatter(
    rng: np.random.Generator,
    specs: dict,
    poses: dict[str, ObjectPose],
    placed: list[tuple[np.ndarray, float]],
    target: Placement,
) -> None:
    """Put each of ``specs`` on a free spot of a fixture top (into ``poses``; ``placed`` holds the
    footprints taken so far and grows)."""
    for name, spec in specs.items():
        spot = _free_spot(rng, spec.footprint, placed, target)
        if spot is None:  # the tops are full: stand it on the floor in a corner, out of the way
            fixture_h, xy = 0.0, np.array([ROOM[1] - 0.3, ROOM[2] + 0.3 + 0.3 * len(poses)])
        else:
            fixture_h, xy = spot[0].height, spot[1]
        poses[name] = ObjectPose(
            np.array([*xy, fixture_h + spec.bottom_offset]), float(rng.uniform(-np.pi, np.pi))
        )
        placed.append((xy, spec.footprint))


def _open_drawer_obstacle(q: float) -> Fixture:
    """Footprint of the drawer pulled out ``q`` metres (front panel and handle)."""
    d = DRAWER
    y0 = d.handle_at(q)[1] - d.handle.radius
    return Fixture(
        "open_drawer",
        center=(d.center_x, (y0 + d.front_y) / 2),
        size=(2 * d.half_width, d.front_y - y0),
        height=d.z[1],
        access=("-y",),
    )


def sample_furniture_layout(
    rng: np.random.Generator, verb: str, name: str, objects: ObjectSet
) -> EpisodeLayout:
    """Sample one Open/Close episode of ``name`` (``"drawer"``/``"fridge"``).

    Open: the articulation starts closed; Close (drawer only): open by a fraction
    :data:`CLOSE_START_OPEN` of its travel. The robot starts in :data:`FURNITURE_START_BOX` in
    front of the handle (the fridge: in front of its body), facing the handle.
    """
    if verb not in ("open", "close"):
        raise ValueError(f"verb must be 'open' or 'close', got {verb!r}")
    spec = furniture(name)
    if verb == "close" and spec is FRIDGE:
        raise ValueError("MiniHAB has no Close Fridge skill (MoPA's SetTable closes the drawer)")
    joint = 0.0 if verb == "open" else float(rng.uniform(*CLOSE_START_OPEN)) * spec.limits[1]
    handle = spec.handle_at(joint)
    fixture = COUNTER if spec is DRAWER else FRIDGE_SLOT
    target = Placement(fixture, "-y", handle[:2].copy())
    poses = _scenery(rng, objects, target)
    extra = (_open_drawer_obstacle(joint),) if spec is DRAWER and joint > 0 else ()
    # MS-HAB measures the drawer's box from its handle (closed), the fridge's from its body.
    origin = spec.handle_at(0.0)[:2] if spec is DRAWER else np.array(FRIDGE_SLOT.center)
    box = (origin, np.array([0.0, -1.0]), FURNITURE_START_BOX[name])  # both open toward -y
    robot = _sample_start(rng, handle[:2], spec.stand(joint), extra, box=box)
    return EpisodeLayout(
        robot=robot,
        target=target,
        goal=None,
        objects=poses,
        joint=joint,
        arm_noise=_arm_noise(rng),
    )
