"""Builds the articulated furniture of :mod:`.furniture` with ``scene.create_articulation_builder()``.

- The counter becomes a fixed-root articulation: the cabinet body (with a slot for the drawer)
  and the top slab are the root link, the drawer (front, box, handle) a prismatic child.
- The fridge: a hollow shell as the fixed root, the door (panel, handle) a revolute child.

Link frames are the world frame of the closed piece (see :mod:`.furniture`), so every box below
is given in world coordinates. PhysX never collides an articulation link with its parent, so the
drawer slides through the body's slot and the door turns against the shell without contacts;
the slot and the shell's opening are there for the cameras.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sapien
from mani_skill.utils.structs import Articulation

from .furniture import DRAWER, FRIDGE, DoorSpec, DrawerSpec
from .layout import COUNTER, FRIDGE_SLOT, Fixture

__all__ = ["build_counter", "build_fridge"]

Box = tuple[Sequence[float], Sequence[float]]  # (centre, half size), world frame

_SLAB = 0.04  # counter top thickness (as the static fixtures of part 1)
_PANEL = 0.02  # drawer walls and fridge shell
_SLOT_GAP = 0.01  # clearance around the drawer in the counter body
_HANDLE_FRICTION = (1.0, 0.9)
# Point a cylinder's axis (its local x) along world y (bar across the door) or world z (upright).
_X_TO_Z = [0.7071068, 0.0, -0.7071068, 0.0]
_X_TO_MINUS_Y = [0.7071068, 0.0, 0.0, -0.7071068]


def _box(lo: Sequence[float], hi: Sequence[float]) -> Box:
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return ((lo + hi) / 2).tolist(), ((hi - lo) / 2).tolist()


def _add_boxes(link, boxes: list[Box], rgba: Sequence[float], density: float = 500.0) -> None:
    mat = sapien.render.RenderMaterial(base_color=list(rgba), roughness=0.6)
    for centre, half in boxes:
        pose = sapien.Pose(p=list(centre))
        link.add_box_collision(pose=pose, half_size=list(half), density=density)
        link.add_box_visual(pose=pose, half_size=list(half), material=mat)


def _add_bar(link, centre: Sequence[float], q: list[float], radius: float, half: float) -> None:
    """A round handle bar (capsule collision: no edges for the fingers to catch on)."""
    pose = sapien.Pose(p=list(centre), q=q)
    phys = sapien.physx.PhysxMaterial(*_HANDLE_FRICTION, 0.0)
    link.add_capsule_collision(pose=pose, radius=radius, half_length=half, material=phys)
    mat = sapien.render.RenderMaterial(base_color=[0.75, 0.75, 0.78, 1.0], roughness=0.25)
    mat.metallic = 0.8
    link.add_capsule_visual(pose=pose, radius=radius, half_length=half, material=mat)


# -- counter and drawer --------------------------------------------------------------------------
def _counter_body(f: Fixture, d: DrawerSpec) -> list[Box]:
    """The body around the drawer's slot, and the top slab."""
    x0, x1, y0, y1 = f.rect()
    top = f.height - _SLAB
    face = d.front_y + _PANEL  # the body's front face, behind the drawer front
    sx0, sx1 = d.center_x - d.half_width - _SLOT_GAP, d.center_x + d.half_width + _SLOT_GAP
    sz0, back = d.z[0] - _SLOT_GAP, face + d.depth + 2 * _SLOT_GAP
    return [
        _box([x0, face, 0.0], [sx0, y1, top]),  # west of the slot
        _box([sx1, face, 0.0], [x1, y1, top]),  # east of the slot
        _box([sx0, face, 0.0], [sx1, y1, sz0]),  # below it
        _box([sx0, back, sz0], [sx1, y1, top]),  # behind it
        _box([x0, y0, top], [x1, y1, f.height]),  # the top slab
    ]


def _drawer_boxes(d: DrawerSpec) -> list[Box]:
    """Front panel, bottom, two sides and back of the drawer (closed position)."""
    x0, x1 = d.center_x - d.half_width, d.center_x + d.half_width
    y0, y1 = d.front_y, d.front_y + _PANEL
    back = y1 + d.depth
    z0, z1 = d.z[0], d.z[1] - 0.03  # the box is lower than the front
    return [
        _box([x0, y0, d.z[0]], [x1, y1, d.z[1]]),
        _box([x0 + _PANEL, y1, z0], [x1 - _PANEL, back, z0 + _PANEL]),
        _box([x0 + _PANEL, y1, z0], [x0 + 2 * _PANEL, back, z1]),
        _box([x1 - 2 * _PANEL, y1, z0], [x1 - _PANEL, back, z1]),
        _box([x0 + _PANEL, back - _PANEL, z0], [x1 - _PANEL, back, z1]),
    ]


def _handle_standoffs(
    centre: np.ndarray, along: np.ndarray, half: float, depth: float
) -> list[Box]:
    """Two small posts from the bar's ends back to the face behind it (``+y``, closed)."""
    boxes = []
    for sign in (-1.0, 1.0):
        end = centre + sign * (half - 0.01) * along
        lo = end - np.array([0.006, 0.0, 0.006])
        hi = end + np.array([0.006, depth, 0.006])
        boxes.append(_box(lo, hi))
    return boxes


def build_counter(scene, rgba: Sequence[float], d: DrawerSpec = DRAWER) -> Articulation:
    """The counter (fixed root: body and top) with its drawer on a prismatic joint along -y."""
    builder = scene.create_articulation_builder()
    root = builder.create_link_builder()
    root.set_name("counter")
    _add_boxes(root, _counter_body(COUNTER, d), rgba)
    drawer = builder.create_link_builder(root)
    drawer.set_name(d.name)
    front = [c * 0.85 for c in rgba[:3]] + [1.0]
    _add_boxes(drawer, _drawer_boxes(d), front, density=d.density)
    h = d.handle_closed
    _add_bar(drawer, h, [1.0, 0.0, 0.0, 0.0], d.handle.radius, d.handle.half_length)
    posts = _handle_standoffs(h, np.array([1.0, 0.0, 0.0]), d.handle.half_length, d.handle.standoff)
    _add_boxes(drawer, posts, [0.7, 0.7, 0.72, 1.0], density=d.density)
    anchor = sapien.Pose(p=[d.center_x, d.front_y, d.handle_z], q=_X_TO_MINUS_Y)
    drawer.set_joint_name(f"{d.name}_joint")
    drawer.set_joint_properties(
        "prismatic", [list(d.limits)], anchor, anchor, friction=d.friction, damping=d.damping
    )
    builder.initial_pose = sapien.Pose()
    counter = builder.build(name=COUNTER.name, fix_root_link=True)
    _set_friction(counter, d.friction)
    return counter


# -- fridge and door -----------------------------------------------------------------------------
def _fridge_shell(spec: DoorSpec) -> list[Box]:
    """Back, sides, top and bottom of the fridge body, open at the front (behind the door)."""
    x0, x1, _, y1 = FRIDGE_SLOT.rect()
    y0 = spec.hinge[1] + spec.thickness
    t, h = 0.04, spec.height
    return [
        _box([x0, y1 - t, 0.0], [x1, y1, h]),
        _box([x0, y0, 0.0], [x0 + t, y1, h]),
        _box([x1 - t, y0, 0.0], [x1, y1, h]),
        _box([x0, y0, h - t], [x1, y1, h]),
        _box([x0, y0, 0.0], [x1, y1, spec.z[0] + t]),
        _box([x0 + t, y0 + 0.1, 0.75], [x1 - t, y1 - t, 0.77]),  # a shelf
    ]


def build_fridge(scene, rgba: Sequence[float], spec: DoorSpec = FRIDGE) -> Articulation:
    """The fridge (fixed shell) with its door on a revolute joint about the vertical hinge axis."""
    builder = scene.create_articulation_builder()
    root = builder.create_link_builder()
    root.set_name("fridge_body")
    _add_boxes(root, _fridge_shell(spec), rgba)
    door = builder.create_link_builder(root)
    door.set_name(f"{spec.name}_door")
    x0, x1 = spec.hinge[0] - spec.width, spec.hinge[0]
    y = spec.hinge[1]
    _add_boxes(
        door,
        [_box([x0, y, spec.z[0]], [x1, y + spec.thickness, spec.z[1]])],
        [min(1.0, c * 1.05) for c in rgba[:3]] + [1.0],
        density=spec.density,
    )
    bar, half = spec.handle_closed, spec.handle.half_length
    _add_bar(door, bar, _X_TO_Z, spec.handle.radius, half)
    posts = _handle_standoffs(bar, np.array([0.0, 0.0, 1.0]), half, spec.handle.standoff)
    _add_boxes(door, posts, [0.7, 0.7, 0.72, 1.0], density=spec.density)
    hinge = sapien.Pose(p=[spec.hinge[0], spec.hinge[1], 0.0], q=_X_TO_Z)
    door.set_joint_name(f"{spec.name}_joint")
    door.set_joint_properties(
        "revolute", [list(spec.limits)], hinge, hinge, friction=spec.friction, damping=spec.damping
    )
    builder.initial_pose = sapien.Pose()
    fridge = builder.build(name=spec.name, fix_root_link=True)
    _set_friction(fridge, spec.friction)
    return fridge


def _set_friction(art: Articulation, friction: float) -> None:
    """ManiSkill's builder applies the joint damping but drops the friction: set it here."""
    for joint in art.active_joints:
        joint.friction = friction
