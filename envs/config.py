"""Structured config of an env (Hydra group ``env``), and the factory that reads it."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["EnvConfig", "make_env_from_config", "register_env_configs"]


@dataclass
class EnvConfig:
    """Arguments of :func:`mopa_rl.envs.make_env` (see its docstring)."""

    env_id: str = "PickCube-v1"
    """ManiSkill / MiniHAB / MS-HAB env id."""
    num_envs: int = 1
    """Sub-envs in one process (more than 1 needs the GPU backend)."""
    obs_mode: str = "rgb"
    """state | rgb | rgbd."""
    sim_backend: str = "auto"
    """auto | cpu | gpu."""
    render_backend: str = "auto"
    """auto | cpu | gpu."""
    embodiment: str = "fetch"
    """Registered embodiment name."""
    image_size: int | None = None
    """Camera resolution (square); None keeps the robot's (Fetch: 128)."""
    max_episode_steps: int | None = None
    """Override of the task's time limit."""
    ignore_terminations: bool = False
    """End episodes only at the time limit."""
    render_mode: str | None = None
    """rgb_array enables third-person frames."""
    reward_mode: str | None = None
    """ManiSkill reward mode; None keeps the task's default."""
    mshab: dict[str, str] = field(default_factory=dict)
    """MS-HAB only: task, split, target."""
    robot_mesh_keep: float | None = None
    """Render the robot from decimated visual meshes (share of triangles kept); None: original."""
    freeze_gc: bool = False
    """Keep what exists once the env is built out of Python's garbage-collector scans."""


def make_env_from_config(cfg: Any, **overrides: Any) -> Any:
    """``make_env(**cfg)`` for an :class:`EnvConfig` (or an OmegaConf node of one)."""
    from omegaconf import OmegaConf

    from .factory import make_env

    if not isinstance(cfg, EnvConfig):
        cfg = OmegaConf.to_object(cfg) if OmegaConf.is_config(cfg) else EnvConfig(**cfg)
    kwargs = {**asdict(cfg), **overrides}
    kwargs["mshab"] = kwargs.get("mshab") or None
    return make_env(**kwargs)


def register_env_configs() -> None:
    """Register :class:`EnvConfig` as ``env/schema`` in Hydra's ConfigStore."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="env", name="schema", node=EnvConfig)
