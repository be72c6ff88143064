"""Builds the MiniHAB kitchen in a ManiSkill scene from primitives only (no downloaded assets).

:func:`build_kitchen` makes the room: procedural floor, walls and dining table (static), and the
counter with its drawer and the fridge with its door (articulations, :mod:`.scene_furniture`);
:func:`build_objects` the movable objects of :mod:`.objects`, one actor per sub-scene (so each
parallel GPU env may have its own sizes and colours) merged into one batched :class:`Actor` per
object name, as ManiSkill's own tasks do with per-env assets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import sapien
from mani_skill.agents.robots.fetch import FETCH_WHEELS_COLLISION_BIT
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.structs import Actor, Articulation

from .layout import ROOM, TABLE, Fixture
from .objects import BowlSpec, BoxSpec, CylinderSpec, ObjectSet, ObjectSpec, SphereSpec
from .scene_furniture import build_counter, build_fridge

__all__ = ["Kitchen", "build_goal_marker", "build_kitchen", "build_objects"]

_SLAB = 0.04  # thickness of counter and table tops
_WALL_HEIGHT = 2.2
# Objects grip better than ManiSkill's default 0.3; the apple also gets angular damping because
# PhysX has no rolling resistance and a sphere would otherwise roll away at a finger touch.
_OBJECT_FRICTION = (0.9, 0.7)
_APPLE_ANGULAR_DAMPING = 3.0


@dataclass
class Kitchen:
    """The room's actors: static ones per name, and the articulated ``counter`` and ``fridge``."""

    ground: Actor
    fixtures: dict[str, list[Actor]]
    counter: Articulation
    fridge: Articulation


def _material(rgba: Sequence[float], roughness: float = 0.6) -> sapien.render.RenderMaterial:
    return sapien.render.RenderMaterial(base_color=list(rgba), roughness=roughness)


def _physx_material() -> sapien.physx.PhysxMaterial:
    return sapien.physx.PhysxMaterial(*_OBJECT_FRICTION, 0.0)


def _static_boxes(
    scene, name: str, boxes: list[tuple[Sequence[float], Sequence[float]]], rgba
) -> Actor:
    """One static actor from ``(centre, half_size)`` boxes (world frame)."""
    builder = scene.create_actor_builder()
    mat = _material(rgba)
    for centre, half in boxes:
        pose = sapien.Pose(p=list(centre))
        builder.add_box_collision(pose=pose, half_size=list(half))
        builder.add_box_visual(pose=pose, half_size=list(half), material=mat)
    builder.initial_pose = sapien.Pose()
    return builder.build_static(name=name)


def _table_boxes(f: Fixture) -> list[tuple[list[float], list[float]]]:
    """Top slab and four legs inset 0.1 m from the corners."""
    (cx, cy), (sx, sy), h = f.center, f.size, f.height
    boxes = [([cx, cy, h - _SLAB / 2], [sx / 2, sy / 2, _SLAB / 2])]
    leg_h = (h - _SLAB) / 2
    for ix in (-1, 1):
        for iy in (-1, 1):
            x, y = cx + ix * (sx / 2 - 0.1), cy + iy * (sy / 2 - 0.1)
            boxes.append(([x, y, leg_h], [0.03, 0.03, leg_h]))
    return boxes


def _wall_boxes() -> list[tuple[list[float], list[float]]]:
    x0, x1, y0, y1 = ROOM
    t, hz = 0.05, _WALL_HEIGHT / 2
    cx, cy, hx, hy = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2 + 2 * t, (y1 - y0) / 2 + 2 * t
    return [
        ([cx, y1 + t, hz], [hx, t, hz]),
        ([cx, y0 - t, hz], [hx, t, hz]),
        ([x1 + t, cy, hz], [t, hy, hz]),
        ([x0 - t, cy, hz], [t, hy, hz]),
    ]


def build_kitchen(scene, rng: np.random.Generator) -> Kitchen:
    """Floor, walls, dining table, counter and fridge, with mild colour jitter drawn from ``rng``."""
    ground = build_ground(scene, floor_width=16, texture_square_len=1)
    # The base is driven by virtual joints; wheels touching the ground would hold it back.
    ground.set_collision_group_bit(group=2, bit_idx=FETCH_WHEELS_COLLISION_BIT, bit=1)

    def tint(base: Sequence[float]) -> list[float]:
        return [*np.clip(np.asarray(base) + rng.uniform(-0.05, 0.05, 3), 0, 1).tolist(), 1.0]

    walls = _static_boxes(scene, "walls", _wall_boxes(), tint((0.82, 0.8, 0.74)))
    counter = build_counter(scene, tint((0.55, 0.4, 0.28)))
    table = _static_boxes(scene, TABLE.name, _table_boxes(TABLE), tint((0.6, 0.45, 0.3)))
    fixtures = {"walls": [walls], TABLE.name: [table]}
    fridge = build_fridge(scene, tint((0.9, 0.9, 0.88)))
    return Kitchen(ground=ground, fixtures=fixtures, counter=counter, fridge=fridge)


# -- movable objects ---------------------------------------------------------------------------
def _add_sphere(builder, spec: SphereSpec) -> None:
    builder.add_sphere_collision(
        radius=spec.radius, material=_physx_material(), density=spec.density
    )
    builder.add_sphere_visual(radius=spec.radius, material=_material(spec.color, 0.4))
    stem = sapien.Pose(p=[0, 0, spec.radius], q=[0.7071068, 0, -0.7071068, 0])
    builder.add_cylinder_visual(
        pose=stem, radius=0.003, half_length=0.008, material=_material((0.3, 0.2, 0.1, 1))
    )


def _add_bowl(builder, spec: BowlSpec) -> None:
    mat, phys = _material(spec.color, 0.3), _physx_material()
    up = sapien.Pose(p=[0, 0, spec.base_thickness / 2], q=[0.7071068, 0, -0.7071068, 0])
    r_base = spec.radius - spec.wall / 2
    builder.add_cylinder_collision(
        pose=up,
        radius=r_base,
        half_length=spec.base_thickness / 2,
        material=phys,
        density=spec.density,
    )
    builder.add_cylinder_visual(
        pose=up, radius=r_base, half_length=spec.base_thickness / 2, material=mat
    )
    for centre, yaw, half in spec.wall_boxes():
        q = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        pose = sapien.Pose(p=centre.tolist(), q=q)
        builder.add_box_collision(
            pose=pose, half_size=half.tolist(), material=phys, density=spec.density
        )
        builder.add_box_visual(pose=pose, half_size=half.tolist(), material=mat)


def _add_cylinder(builder, spec: CylinderSpec) -> None:
    up = sapien.Pose(p=[0, 0, spec.height / 2], q=[0.7071068, 0, -0.7071068, 0])
    builder.add_cylinder_collision(
        pose=up,
        radius=spec.radius,
        half_length=spec.height / 2,
        material=_physx_material(),
        density=spec.density,
    )
    builder.add_cylinder_visual(
        pose=up, radius=spec.radius, half_length=spec.height / 2, material=_material(spec.color)
    )


def _add_box(builder, spec: BoxSpec) -> None:
    pose = sapien.Pose(p=[0, 0, spec.half_size[2]])
    builder.add_box_collision(
        pose=pose, half_size=list(spec.half_size), material=_physx_material(), density=spec.density
    )
    builder.add_box_visual(
        pose=pose, half_size=list(spec.half_size), material=_material(spec.color)
    )


_ADDERS = {
    SphereSpec: _add_sphere,
    BowlSpec: _add_bowl,
    CylinderSpec: _add_cylinder,
    BoxSpec: _add_box,
}


def _build_one(scene, name: str, spec: ObjectSpec, scene_idx: int, park: Sequence[float]) -> Actor:
    builder = scene.create_actor_builder()
    _ADDERS[type(spec)](builder, spec)
    builder.set_scene_idxs([scene_idx])
    # Distinct parking spots: actors must not overlap before the first episode places them.
    builder.initial_pose = sapien.Pose(p=list(park))
    actor = builder.build(name=f"{name}-{scene_idx}")
    if isinstance(spec, SphereSpec):
        actor.set_angular_damping(_APPLE_ANGULAR_DAMPING)
    return actor


def build_objects(env, object_sets: Sequence[ObjectSet]) -> dict[str, Actor]:
    """One merged actor per object name over the sub-scenes (``object_sets[i]`` for sub-scene i)."""
    merged: dict[str, Actor] = {}
    names = list(object_sets[0].all())
    for k, name in enumerate(names):
        parts = []
        for i, objects in enumerate(object_sets):
            park = (ROOM[0] + 0.3 + 0.3 * k, ROOM[2] + 0.3, 0.2)
            parts.append(_build_one(env.scene, name, objects.all()[name], i, park))
            env.remove_from_state_dict_registry(parts[-1])
        merged[name] = Actor.merge(parts, name=name)
        env.add_to_state_dict_registry(merged[name])
    return merged


def build_goal_marker(scene, name: str, radius: float, rgba: Sequence[float]) -> Actor:
    """A visual-only kinematic sphere (hidden from the robot's cameras by the env)."""
    builder = scene.create_actor_builder()
    builder.add_sphere_visual(radius=radius, material=_material(rgba))
    builder.initial_pose = sapien.Pose(p=[0, 0, -1])
    return builder.build_kinematic(name=name)
