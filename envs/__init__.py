"""The simulator layer, installed as ``mopa_rl.envs``: everything that imports ManiSkill/SAPIEN.

``make_env(env_id, num_envs=1, obs_mode="rgb", ...)`` returns a TorchRL :class:`ManiSkillEnv` for
ManiSkill's built-in Fetch tasks, MiniHAB and MS-HAB; ``make_demonstrator(env)`` the privileged
feedback demonstrator of a MiniHAB env (a TensorDict module writing ``"action"``);
``SkillCycleEnv(envs)`` plays several skill envs in one slot, switching at resets.
"""

# Must run before anything imports mani_skill: it fixes ManiSkill's asset folder.
from .assets import MissingAssetsError, check_maniskill_assets, default_asset_dir  # isort: skip
from .factory import list_env_ids, make_env, resolve_backends
from .maniskill_env import OBS_MODES, ManiSkillEnv
from .mshab import MSHAB_ENV_IDS, make_mshab_gym_env
from .observations import StateLayout
from .skill_cycle import SkillCycleEnv
from .vulkan import VulkanUnavailableError, probe_render_device

# Registers the MiniHAB skill ids with ManiSkill (mopa_rl.envs.minihab.SUITES lists them).
from . import minihab  # noqa: F401  isort: skip
from .minihab.demonstrators import MiniHABDemonstrator, make_demonstrator  # isort: skip

__all__ = [
    "MSHAB_ENV_IDS",
    "OBS_MODES",
    "ManiSkillEnv",
    "MiniHABDemonstrator",
    "MissingAssetsError",
    "SkillCycleEnv",
    "StateLayout",
    "VulkanUnavailableError",
    "check_maniskill_assets",
    "default_asset_dir",
    "list_env_ids",
    "make_demonstrator",
    "make_env",
    "make_mshab_gym_env",
    "probe_render_device",
    "resolve_backends",
]
