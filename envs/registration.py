"""MiniHAB's env ids for tools that make envs by name (ManiSkill's ``replay_trajectory``,
``gymnasium.make``) in a process that never imported ``mopa_rl``.

Two routes, because gymnasium changed how it finds third-party envs:

- :func:`register_envs` is the package's ``gymnasium.envs`` entry point (``pyproject.toml``,
  name ``__root__``: no namespace). Gymnasium 0.26-0.29 call it when ``gymnasium`` is imported; so
  can any tool that loads that entry-point group.
- Gymnasium 1.x (1.4 here) dropped that plugin loader, but ``gymnasium.make("module:EnvId")`` still
  imports ``module`` before looking ``EnvId`` up. MiniHAB trajectory files therefore record
  ``env_info.env_id`` as :func:`gym_env_id` (``"mopa_rl.envs.registration:MiniHAB-PickApple-v0"``),
  and ``python -m mani_skill.trajectory.replay_trajectory --traj-path <file>`` replays them as it
  is. :func:`plain_env_id` strips the prefix.

Importing this module registers the ids (that is what the ``module:`` form relies on).
"""

from __future__ import annotations

__all__ = ["GYM_MODULE_PREFIX", "gym_env_id", "plain_env_id", "register_envs"]

#: What ``gymnasium.make`` imports before looking a MiniHAB id up (spelled out: files keep it).
GYM_MODULE_PREFIX = "mopa_rl.envs.registration:"


def register_envs() -> None:
    """Register every MiniHAB skill id with ManiSkill and gymnasium (idempotent)."""
    from . import minihab  # noqa: F401  (its skill modules register the ids on import)


def gym_env_id(env_id: str) -> str:
    """``env_id`` as ``gymnasium.make`` finds it from a fresh process (``"<module>:<id>"``)."""
    return env_id if ":" in env_id else GYM_MODULE_PREFIX + env_id


def plain_env_id(env_id: str) -> str:
    """The registered id without a ``"<module>:"`` prefix."""
    return env_id.rsplit(":", 1)[-1]


register_envs()
