"""MiniHAB: a download-free household suite mirroring ManiSkill-HAB (Fetch, cameras, 42-D state, 11-D actions).

Importing this package registers the skill env ids with ManiSkill (``MiniHAB-PickApple-v0``,
``MiniHAB-PickBowl-v0``, ``MiniHAB-PlaceApple-v0``, ``MiniHAB-PlaceBowl-v0``,
``MiniHAB-OpenFridge-v0``, ``MiniHAB-OpenDrawer-v0``, ``MiniHAB-CloseDrawer-v0``); ``SUITES``
lists them per suite. Build one with :func:`mopa_rl.envs.make_env` and label any of its states with
:func:`make_demonstrator` (or, inside worker processes, the :class:`DemonstratorLabel` transform).
"""

from .suites import MAX_EPISODE_STEPS, SKILLS, SUITES, SkillSpec, suite_skills  # isort: skip
from .demonstrator_label import DEMONSTRATOR_ACTION_KEY, DemonstratorLabel
from .demonstrators import MiniHABDemonstrator, make_demonstrator
from .env import MiniHABEnv
from .skills import (
    SKILL_ENVS,
    CloseDrawerEnv,
    OpenDrawerEnv,
    OpenFridgeEnv,
    PickAppleEnv,
    PickBowlEnv,
    PlaceAppleEnv,
    PlaceBowlEnv,
)

__all__ = [
    "DEMONSTRATOR_ACTION_KEY",
    "MAX_EPISODE_STEPS",
    "SKILLS",
    "SKILL_ENVS",
    "SUITES",
    "CloseDrawerEnv",
    "DemonstratorLabel",
    "MiniHABDemonstrator",
    "MiniHABEnv",
    "OpenDrawerEnv",
    "OpenFridgeEnv",
    "PickAppleEnv",
    "PickBowlEnv",
    "PlaceAppleEnv",
    "PlaceBowlEnv",
    "SkillSpec",
    "make_demonstrator",
    "suite_skills",
]
