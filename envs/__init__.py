"""The simulator layer, installed as ``mopa_rl.envs``: everything that imports ManiSkill/SAPIEN.

``make_env(env_id, num_envs=1, obs_mode="rgb", ...)`` returns a TorchRL :class:`ManiSkillEnv` for
ManiSkill's built-in Fetch tasks, MiniHAB and MS-HAB.
"""

# Must run before anything imports mani_skill: it fixes ManiSkill's asset folder.
from .assets import MissingAssetsError, check_maniskill_assets, default_asset_dir  # isort: skip
from .factory import list_env_ids, make_env, resolve_backends
from .maniskill_env import OBS_MODES, ManiSkillEnv
from .mshab import MSHAB_ENV_IDS, make_mshab_gym_env
from .observations import StateLayout
from .vulkan import VulkanUnavailableError, probe_render_device

__all__ = [
    "MSHAB_ENV_IDS",
    "OBS_MODES",
    "ManiSkillEnv",
    "MissingAssetsError",
    "StateLayout",
    "VulkanUnavailableError",
    "check_maniskill_assets",
    "default_asset_dir",
    "list_env_ids",
    "make_env",
    "make_mshab_gym_env",
    "probe_render_device",
    "resolve_backends",
]
