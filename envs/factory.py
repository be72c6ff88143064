"""``make_env``: one entry point for ManiSkill built-in tasks, MiniHAB and MS-HAB envs."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from mopa_rl.embodiment import Embodiment, get_embodiment

from .assets import check_maniskill_assets
from .maniskill_env import OBS_MODES, ManiSkillEnv
from .mshab import MSHAB_ENV_IDS, make_mshab_gym_env
from .robot_lod import lod_agent
from .vulkan import SETUP_HINT, VulkanUnavailableError, is_vulkan_error

__all__ = ["list_env_ids", "make_env", "resolve_backends"]

_SIM_BACKENDS = {
    "cpu": "cpu",
    "gpu": "physx_cuda",
    "cuda": "physx_cuda",
    "physx_cuda": "physx_cuda",
}
_RENDER_BACKENDS = {"cpu": "cpu", "gpu": "gpu", "cuda": "gpu", "sapien_cuda": "gpu"}


def _registered_envs() -> dict[str, Any]:
    import mani_skill.envs  # noqa: F401  (registers ManiSkill's built-in envs)
    from mani_skill.utils.registration import REGISTERED_ENVS

    return REGISTERED_ENVS


def list_env_ids(robot: str = "fetch") -> dict[str, list[str]]:
    """Env ids ``make_env`` accepts, grouped: ``{"maniskill": [...], "mshab": [...]}``.

    ManiSkill ids are those whose task supports ``robot`` (some need downloaded assets; building
    them without says which).
    """
    groups: dict[str, list[str]] = {"minihab": [], "maniskill": [], "mshab": list(MSHAB_ENV_IDS)}
    for env_id, spec in _registered_envs().items():
        if robot not in (getattr(spec.cls, "SUPPORTED_ROBOTS", None) or []):
            continue
        groups["minihab" if env_id.startswith("MiniHAB-") else "maniskill"].append(env_id)
    return {k: sorted(v) for k, v in groups.items()}


def resolve_backends(sim_backend: str, render_backend: str, num_envs: int) -> tuple[str, str]:
    """ManiSkill backend names for ``"auto"``/``"cpu"``/``"gpu"`` requests; refuses what cannot run."""
    cuda = torch.cuda.is_available()
    sim = ("gpu" if cuda else "cpu") if sim_backend == "auto" else sim_backend
    render = ("gpu" if cuda else "cpu") if render_backend == "auto" else render_backend
    if sim not in _SIM_BACKENDS:
        raise ValueError(f"sim_backend must be auto|cpu|gpu, got {sim_backend!r}")
    if render not in _RENDER_BACKENDS:
        raise ValueError(f"render_backend must be auto|cpu|gpu, got {render_backend!r}")
    sim, render = _SIM_BACKENDS[sim], _RENDER_BACKENDS[render]
    if sim == "physx_cuda" and not cuda:
        raise ValueError("sim_backend='gpu' needs CUDA, and torch sees no GPU; use 'cpu' or 'auto'")
    if sim == "cpu" and num_envs != 1:
        raise ValueError(
            f"the CPU simulation backend runs one env per process (num_envs=1), got num_envs={num_envs}. "
            "Use torchrl.envs.ParallelEnv or a MultiSyncCollector over several processes, or a GPU "
            "(sim_backend='gpu') for many envs in one process."
        )
    return sim, render


def make_env(
    env_id: str,
    num_envs: int = 1,
    obs_mode: str = "rgb",
    *,
    sim_backend: str = "auto",
    render_backend: str = "auto",
    embodiment: str | Embodiment | Mapping[str, Any] = "fetch",
    cameras: Sequence[str] | None = None,
    image_size: int | tuple[int, int] | None = None,
    max_episode_steps: int | None = None,
    instruction: str | Sequence[str] | None = None,
    ignore_terminations: bool = False,
    render_mode: str | None = None,
    reward_mode: str | None = None,
    mshab: Mapping[str, str] | None = None,
    seed: int | None = None,
    seed_range: tuple[int, int] | None = None,
    info_keys: Mapping[str, torch.dtype] | None = None,
    render_on_demand: bool = False,
    robot_mesh_keep: float | None = None,
    freeze_gc: bool = False,
    **gym_kwargs: Any,
) -> ManiSkillEnv:
    """Build a TorchRL env (:class:`ManiSkillEnv`) for a ManiSkill, MiniHAB or MS-HAB task.

    Args:
        env_id: e.g. ``"PickCube-v1"``, ``"MiniHAB-PickApple-v0"``, ``"PickSubtaskTrain-v0"``.
        num_envs: batch size; more than 1 needs the GPU backend.
        obs_mode: ``"state"`` (no rendering), ``"rgb"`` or ``"rgbd"``.
        sim_backend / render_backend: ``"auto"`` (GPU when torch sees one), ``"cpu"`` or ``"gpu"``.
        embodiment: robot layout (registry name, :class:`Embodiment` or a mapping of its fields).
        cameras: cameras to expose (default: the embodiment's, Fetch: fetch_head and fetch_hand).
        image_size: camera resolution, ``S`` or ``(H, W)`` (default: the robot's, Fetch 128x128).
        max_episode_steps: override the task's time limit.
        instruction: override the language instruction.
        ignore_terminations: end episodes only at the time limit.
        render_mode: ``"rgb_array"`` enables :meth:`ManiSkillEnv.render` (third-person camera).
        reward_mode: ManiSkill reward mode (``"normalized_dense"``, ``"sparse"``, ...).
        mshab: for MS-HAB ids: ``{"task": "set_table", "split": "train", "target": "all"}``.
        seed: seeds the episode-seed generator (same as calling ``env.set_seed(seed)``).
        seed_range: ``(low, high)`` the generator draws episode seeds from (default all).
        info_keys: the exact ``("info", ...)`` entries (name -> ``torch.bool``/``torch.float32``),
            entries the task does not report filled with "not applicable" values, so envs of
            different tasks stack (MiniHAB: ``mopa_rl.envs.minihab.info_keys.info_keys_for``);
            ``None``: the task's own (see :class:`ManiSkillEnv`).
        render_on_demand: skip the cameras on steps whose input has ``"observe_next"`` False
            (:func:`mopa_rl.models.make_chunk_executor` sets it between replans).
        robot_mesh_keep: render the robot from visual meshes decimated to this share of their
            triangles, in ``(0, 1)`` (:mod:`mopa_rl.envs.robot_lod`; built once, cached in the
            asset folder). Simulation and collision geometry are unchanged, only images differ:
            0.25 renders MiniHAB's two cameras about 2x faster (``docs/results.md``). ``None``:
            the original meshes.
        freeze_gc: keep the objects alive once the env is built out of Python's cyclic garbage
            collector until the env is closed (:class:`ManiSkillEnv`): less collector time in long
            stored rollouts; off by default.
        gym_kwargs: forwarded to ``gym.make``.

    Raises:
        KeyError: unknown ``env_id`` (the message lists the known ones).
        MissingAssetsError: assets or packages the env needs are not present.
        VulkanUnavailableError: SAPIEN found no Vulkan device (run ``make setup``).
    """
    import gymnasium as gym

    if obs_mode not in OBS_MODES:
        raise ValueError(f"obs_mode must be one of {sorted(OBS_MODES)}, got {obs_mode!r}")
    emb = get_embodiment(embodiment)
    sim, render = resolve_backends(sim_backend, render_backend, num_envs)
    kwargs: dict[str, Any] = {
        "num_envs": num_envs,
        "obs_mode": OBS_MODES[obs_mode],
        "control_mode": emb.control_mode,
        "sim_backend": sim,
        "render_backend": render,
        "robot_uids": emb.name if robot_mesh_keep is None else lod_agent(emb.name, robot_mesh_keep),
        **gym_kwargs,
    }
    if image_size is not None:
        h, w = (image_size, image_size) if isinstance(image_size, int) else image_size
        kwargs["sensor_configs"] = {"width": int(w), "height": int(h)}
    for name, value in (
        ("max_episode_steps", max_episode_steps),
        ("render_mode", render_mode),
        ("reward_mode", reward_mode),
    ):
        if value is not None:
            kwargs[name] = value
    try:
        if env_id in MSHAB_ENV_IDS:
            gym_env = make_mshab_gym_env(env_id, **dict(mshab or {}), **kwargs)
        else:
            registered = _registered_envs()
            if env_id not in registered:
                known = list_env_ids(emb.name)
                raise KeyError(
                    f"unknown env id {env_id!r}; known ids for robot {emb.name!r}: {known}"
                )
            supported = getattr(registered[env_id].cls, "SUPPORTED_ROBOTS", None) or []
            if emb.name not in supported:
                raise ValueError(
                    f"env {env_id!r} does not support robot {emb.name!r} (it supports {supported})"
                )
            check_maniskill_assets(env_id)
            gym_env = gym.make(env_id, **kwargs)
    except RuntimeError as err:
        if is_vulkan_error(err):
            raise VulkanUnavailableError(
                f"{SETUP_HINT} (while building {env_id!r}: {err})"
            ) from err
        raise
    env = ManiSkillEnv(
        gym_env,
        embodiment=emb,
        obs_mode=obs_mode,
        env_id=env_id,
        cameras=cameras,
        instruction=instruction,
        ignore_terminations=ignore_terminations,
        seed_range=seed_range,
        info_keys=info_keys,
        render_on_demand=render_on_demand,
        freeze_gc=freeze_gc,
    )
    if seed is not None:
        env.set_seed(seed)
    return env
