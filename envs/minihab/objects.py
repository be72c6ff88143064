"""Object geometry of MiniHAB and its per-episode jitter (sizes and colours), simulator-free.

Every object is built from primitives (:mod:`.scene` turns these specs into SAPIEN actors):

- ``apple``: a sphere; the actor origin is its centre.
- ``bowl``: a real concave bowl, a disc base plus a ring of wall boxes, so an apple can sit in it;
  the actor origin is the centre of the base's underside.
- distractors ``cup``, ``can`` (cylinders) and ``butter`` (a flat box), origins at their bottom centre.

Sizes are kept inside what Fetch's gripper takes: it opens to 0.10 m, its palm sits 0.032 m behind
the finger-pad centre and the pads reach 0.031 m ahead of it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["BowlSpec", "BoxSpec", "CylinderSpec", "ObjectSet", "SphereSpec", "sample_objects"]

RGBA = tuple[float, float, float, float]


def _jitter_color(
    rng: np.random.Generator, base: tuple[float, float, float], amount: float
) -> RGBA:
    rgb = np.clip(np.asarray(base) + rng.uniform(-amount, amount, 3), 0.0, 1.0)
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0)


@dataclass(frozen=True)
class SphereSpec:
    """A sphere of ``radius`` (origin at the centre)."""

    radius: float
    color: RGBA
    density: float = 550.0  # an apple of radius 0.035 m weighs about 0.1 kg

    @property
    def bottom_offset(self) -> float:
        """Height of the origin above the surface the object rests on."""
        return self.radius

    @property
    def footprint(self) -> float:
        """Radius of the object's footprint (for spacing placements)."""
        return self.radius


@dataclass(frozen=True)
class BowlSpec:
    """A bowl: base disc ``base_thickness`` thick, walls ``height`` tall in total, ``wall`` thick.

    ``segments`` wall boxes approximate the round wall; the origin is the base's underside centre.
    """

    radius: float
    height: float
    color: RGBA
    # A rim grasp carries the bowl's weight times its radius as a friction couple across the wall:
    # a thick wall and a light (plastic, about 0.08 kg) bowl keep the finger contact forces
    # within MS-HAB's 30 degree grasp test.
    wall: float = 0.012
    base_thickness: float = 0.008
    segments: int = 20
    density: float = 180.0

    @property
    def bottom_offset(self) -> float:
        return 0.0

    @property
    def footprint(self) -> float:
        return self.radius

    @property
    def inner_floor(self) -> float:
        """Height of the inside floor above the origin (where a placed object rests)."""
        return self.base_thickness

    def wall_boxes(self) -> list[tuple[np.ndarray, float, np.ndarray]]:
        """One ``(centre (3,), yaw, half_size (3,))`` per wall box, in the bowl's frame."""
        mid = self.radius - self.wall / 2
        # Each box spans its angular sector (plus a little overlap so the ring has no gaps).
        half_len = mid * np.tan(np.pi / self.segments) + self.wall / 2
        half_h = (self.height - self.base_thickness) / 2
        boxes = []
        for i in range(self.segments):
            yaw = 2 * np.pi * i / self.segments
            centre = np.array([mid * np.cos(yaw), mid * np.sin(yaw), self.base_thickness + half_h])
            boxes.append((centre, yaw, np.array([self.wall / 2, half_len, half_h])))
        return boxes


@dataclass(frozen=True)
class CylinderSpec:
    """An upright cylinder (origin at the bottom centre)."""

    radius: float
    height: float
    color: RGBA
    density: float = 400.0

    @property
    def bottom_offset(self) -> float:
        return 0.0

    @property
    def footprint(self) -> float:
        return self.radius


@dataclass(frozen=True)
class BoxSpec:
    """A box with ``half_size`` ``(hx, hy, hz)`` (origin at the bottom centre)."""

    half_size: tuple[float, float, float]
    color: RGBA
    density: float = 400.0

    @property
    def bottom_offset(self) -> float:
        return 0.0

    @property
    def footprint(self) -> float:
        return float(np.hypot(self.half_size[0], self.half_size[1]))


ObjectSpec = SphereSpec | BowlSpec | CylinderSpec | BoxSpec


@dataclass(frozen=True)
class ObjectSet:
    """The movable objects of one episode: the two task objects and the distractors."""

    apple: SphereSpec
    bowl: BowlSpec
    distractors: dict[str, ObjectSpec] = field(default_factory=dict)

    def all(self) -> dict[str, ObjectSpec]:
        return {"apple": self.apple, "bowl": self.bowl, **self.distractors}


def sample_objects(rng: np.random.Generator) -> ObjectSet:
    """Mild size and colour jitter around the nominal objects (one draw per episode)."""
    apple = SphereSpec(
        radius=float(rng.uniform(0.032, 0.038)),
        color=_jitter_color(rng, (0.78, 0.1, 0.08), 0.08),
    )
    bowl = BowlSpec(
        radius=float(rng.uniform(0.08, 0.09)),
        height=float(rng.uniform(0.064, 0.072)),
        color=_jitter_color(rng, (0.85, 0.88, 0.92), 0.08),
    )
    distractors: dict[str, ObjectSpec] = {
        "cup": CylinderSpec(
            radius=float(rng.uniform(0.032, 0.038)),
            height=float(rng.uniform(0.08, 0.095)),
            color=_jitter_color(rng, (0.2, 0.45, 0.8), 0.1),
        ),
        "can": CylinderSpec(
            radius=float(rng.uniform(0.030, 0.034)),
            height=float(rng.uniform(0.09, 0.10)),
            color=_jitter_color(rng, (0.85, 0.7, 0.1), 0.1),
        ),
        "butter": BoxSpec(
            half_size=tuple(float(v) for v in rng.uniform(0.9, 1.1, 3) * (0.07, 0.045, 0.025)),
            color=_jitter_color(rng, (0.95, 0.9, 0.55), 0.06),
        ),
    }
    return ObjectSet(apple=apple, bowl=bowl, distractors=distractors)
