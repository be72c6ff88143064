"""MiniHAB skills and suites as plain data (importing this builds nothing).

``SUITES["MiniHAB-SetTable"]`` lists the env ids of the suite in the paper's order: Pick Apple,
Pick Bowl, Place Apple, Place Bowl, Open Fridge, Open Drawer, Close Drawer.
``SUITES["MiniHAB-Drawer"]`` is its two drawer skills alone: the quickstart's suite, the part of
SetTable that a policy learns on a CPU in minutes (MS-HAB has no such suite; it is a subset).
``SUITES["MiniHAB-Pick"]`` and ``SUITES["MiniHAB-Place"]`` are its two Pick and two Place skills
(MS-HAB's own Pick and Place skills span every object likewise): the grasp of a free object is
where imitation broke first (docs/results.md).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MAX_EPISODE_STEPS", "SKILLS", "SUITES", "SkillSpec", "suite_skills"]

#: Every MiniHAB skill ends after this many control steps (MS-HAB's subtask horizon).
MAX_EPISODE_STEPS = 200


@dataclass(frozen=True)
class SkillSpec:
    """One skill: its env id, verb (``pick``/``place``/``open``/``close``), object (``apple``/
    ``bowl``, or for Open/Close the articulated ``fridge``/``drawer``) and language instruction."""

    env_id: str
    verb: str
    obj: str
    instruction: str


SKILLS: dict[str, SkillSpec] = {
    s.env_id: s
    for s in (
        SkillSpec("MiniHAB-PickApple-v0", "pick", "apple", "pick up the apple from the counter"),
        SkillSpec("MiniHAB-PickBowl-v0", "pick", "bowl", "pick up the bowl from the counter"),
        SkillSpec(
            "MiniHAB-PlaceApple-v0",
            "place",
            "apple",
            "place the apple in the bowl on the dining table",
        ),
        SkillSpec("MiniHAB-PlaceBowl-v0", "place", "bowl", "place the bowl on the dining table"),
        SkillSpec("MiniHAB-OpenFridge-v0", "open", "fridge", "open the fridge"),
        SkillSpec("MiniHAB-OpenDrawer-v0", "open", "drawer", "open the drawer of the counter"),
        SkillSpec("MiniHAB-CloseDrawer-v0", "close", "drawer", "close the drawer of the counter"),
    )
}

SUITES: dict[str, tuple[str, ...]] = {
    "MiniHAB-SetTable": (
        "MiniHAB-PickApple-v0",
        "MiniHAB-PickBowl-v0",
        "MiniHAB-PlaceApple-v0",
        "MiniHAB-PlaceBowl-v0",
        "MiniHAB-OpenFridge-v0",
        "MiniHAB-OpenDrawer-v0",
        "MiniHAB-CloseDrawer-v0",
    ),
    "MiniHAB-Drawer": ("MiniHAB-OpenDrawer-v0", "MiniHAB-CloseDrawer-v0"),
    "MiniHAB-Pick": ("MiniHAB-PickApple-v0", "MiniHAB-PickBowl-v0"),
    "MiniHAB-Place": ("MiniHAB-PlaceApple-v0", "MiniHAB-PlaceBowl-v0"),
}


def suite_skills(suite: str) -> tuple[str, ...]:
    """The env ids of ``suite``; the error lists the known suites."""
    try:
        return SUITES[suite]
    except KeyError:
        raise KeyError(f"unknown MiniHAB suite {suite!r}; known suites: {sorted(SUITES)}") from None
