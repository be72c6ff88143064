"""Saving a ManiSkill env's state and restoring it into the same env or another one of its task.

What "what would the demonstrator do from here" needs (DAgger's chunk labels, the takeover
diagnostic): a copy of the state the learner reached, played out somewhere else. A
:class:`SimState` holds

- the episode seed of every sub-env (MiniHAB rebuilds the scene from it: a restore into another
  env first resets it with that seed, so sizes, colours and the layout are the same);
- ManiSkill's ``get_state_dict()``: actor and articulation poses, velocities, joints and any
  controller state;
- the episode's bookkeeping that is not physics: the elapsed steps (checks, the time limit) and
  the task's own counters (MiniHAB's running contact force; a task declares them with
  ``get_episode_state()`` / ``set_episode_state(state)``).

Fidelity: SAPIEN recomputes link poses from the restored joints, so a restored state equals the
saved one up to float rounding (about 5e-7 m), and PhysX's contact caches are not part of any
state. A play-out from a restored state therefore matches the original continuation only to about
1e-5 in the actions over tens of steps (measured in ``tests/envs/test_sim_state.py``), not bit for
bit. Restore into a *second* env (:func:`restore_state` on a twin) when the first must go on
exactly as if nothing had been simulated: saving reads the simulator and changes nothing.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase

__all__ = ["SimState", "restore_state", "save_state"]


@dataclass(frozen=True)
class SimState:
    """One moment of an env's episode (every sub-env), detached from the env.

    Attributes:
        env_id: the task it was saved from (a restore into another task is refused).
        seeds: the episode seed of each sub-env ``(B,)``.
        physics: ManiSkill's ``get_state_dict()``, cloned.
        elapsed_steps: control steps since the reset ``(B,)`` int32.
        episode: the task's ``get_episode_state()`` (empty for tasks without one), cloned.
    """

    env_id: str
    seeds: tuple[int, ...]
    physics: dict[str, Any]
    elapsed_steps: torch.Tensor
    episode: dict[str, torch.Tensor]


def save_state(env: Any) -> SimState:
    """The current state of ``env`` (a :class:`~mopa_rl.envs.ManiSkillEnv`); ``env`` is unchanged."""
    base = env.gym_env.unwrapped
    episode = base.get_episode_state() if hasattr(base, "get_episode_state") else {}
    return SimState(
        env_id=env.env_id,
        seeds=tuple(int(s) for s in env.episode_seeds),
        physics=copy.deepcopy(base.get_state_dict()),
        elapsed_steps=base.elapsed_steps.clone(),
        episode={k: v.clone() for k, v in episode.items()},
    )


def restore_state(env: Any, state: SimState, *, rebuild: bool = True) -> TensorDictBase:
    """Put ``env`` into ``state``; returns the observation tensordict of that state, as ``reset``
    returns one (``done`` False), to step from.

    ``env`` is first reset with the state's episode seeds (the scene is the seed's), then the
    physics and bookkeeping are set. ``env`` may be the env the state came from or another env
    of the same task and batch size (any obs mode). ``rebuild=False`` keeps the scene where the
    task would not rebuild it on a reset anyway (``reconfiguration_freq=0``): only right when
    ``env`` was last rebuilt for these same seeds (then a restore costs a few ms instead of a
    scene build, about 90 ms for a MiniHAB skill).

    Raises:
        ValueError: ``env`` is another task or batch size than the state's.
    """
    if env.env_id != state.env_id or env.num_envs != len(state.seeds):
        raise ValueError(
            f"cannot restore a state of {state.env_id!r} ({len(state.seeds)} sub-envs) into "
            f"{env.env_id!r} ({env.num_envs} sub-envs)"
        )
    env.reset(seed=list(state.seeds) if env.num_envs > 1 else state.seeds[0], reconfigure=rebuild)
    base = env.gym_env.unwrapped
    base.set_state_dict(copy.deepcopy(state.physics))
    base._elapsed_steps[:] = state.elapsed_steps.to(base._elapsed_steps.device)
    if state.episode:
        base.set_episode_state({k: v.clone() for k, v in state.episode.items()})
    return env.observe()
