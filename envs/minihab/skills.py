"""The MiniHAB skill envs, registered with ManiSkill (``gym.make("MiniHAB-PickApple-v0", ...)``)."""

from __future__ import annotations

from mani_skill.utils.registration import register_env

from .env import MiniHABEnv
from .suites import MAX_EPISODE_STEPS, SKILLS

__all__ = [
    "SKILL_ENVS",
    "CloseDrawerEnv",
    "OpenDrawerEnv",
    "OpenFridgeEnv",
    "PickAppleEnv",
    "PickBowlEnv",
    "PlaceAppleEnv",
    "PlaceBowlEnv",
]


@register_env("MiniHAB-PickApple-v0", max_episode_steps=MAX_EPISODE_STEPS)
class PickAppleEnv(MiniHABEnv):
    """Drive to the counter, pick up the apple, return the arm to rest holding it."""

    skill = SKILLS["MiniHAB-PickApple-v0"]


@register_env("MiniHAB-PickBowl-v0", max_episode_steps=MAX_EPISODE_STEPS)
class PickBowlEnv(MiniHABEnv):
    """Drive to the counter, pick up the bowl by its rim, return the arm to rest holding it."""

    skill = SKILLS["MiniHAB-PickBowl-v0"]


@register_env("MiniHAB-PlaceApple-v0", max_episode_steps=MAX_EPISODE_STEPS)
class PlaceAppleEnv(MiniHABEnv):
    """Start holding the apple; put it into the bowl on the dining table; arm back to rest."""

    skill = SKILLS["MiniHAB-PlaceApple-v0"]


@register_env("MiniHAB-PlaceBowl-v0", max_episode_steps=MAX_EPISODE_STEPS)
class PlaceBowlEnv(MiniHABEnv):
    """Start holding the bowl; set it down on the dining table at the goal; arm back to rest."""

    skill = SKILLS["MiniHAB-PlaceBowl-v0"]


@register_env("MiniHAB-OpenFridge-v0", max_episode_steps=MAX_EPISODE_STEPS)
class OpenFridgeEnv(MiniHABEnv):
    """Drive to the fridge, grasp the door handle, swing the door open (beyond 75%); arm to rest."""

    skill = SKILLS["MiniHAB-OpenFridge-v0"]


@register_env("MiniHAB-OpenDrawer-v0", max_episode_steps=MAX_EPISODE_STEPS)
class OpenDrawerEnv(MiniHABEnv):
    """Drive to the counter, grasp the drawer handle, pull it open (beyond 90%); arm to rest."""

    skill = SKILLS["MiniHAB-OpenDrawer-v0"]


@register_env("MiniHAB-CloseDrawer-v0", max_episode_steps=MAX_EPISODE_STEPS)
class CloseDrawerEnv(MiniHABEnv):
    """Start with the drawer open; push it closed (below 1%); arm back to rest."""

    skill = SKILLS["MiniHAB-CloseDrawer-v0"]


#: env id -> env class.
SKILL_ENVS: dict[str, type[MiniHABEnv]] = {
    cls.skill.env_id: cls
    for cls in (
        PickAppleEnv,
        PickBowlEnv,
        PlaceAppleEnv,
        PlaceBowlEnv,
        OpenFridgeEnv,
        OpenDrawerEnv,
        CloseDrawerEnv,
    )
}
