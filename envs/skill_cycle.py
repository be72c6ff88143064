"""One env slot that runs several skill envs in turn, switching skill at every full reset.

A CPU simulation is one process per env, and a worker process per skill oversubscribes a small
machine (seven SetTable skills on two cores). :class:`SkillCycleEnv` lets one worker hold several
already built skill envs and play them episode by episode: reset 1 starts skill 0, reset 2 skill
1, ... (round robin). The held envs must have identical specs, which envs of different MiniHAB
skills have when built with the same ``info_keys``
(:func:`mopa_rl.envs.minihab.info_keys.info_keys_for`); a collector or ``ParallelEnv`` over cycle
envs then stacks their outputs like those of any other env.

Building a MiniHAB env takes seconds; holding them (rather than rebuilding at each switch) costs
memory only (each one rebuilds its scene on reset anyway).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from tensordict import TensorDictBase
from torchrl.envs import EnvBase

__all__ = ["SkillCycleEnv"]


class SkillCycleEnv(EnvBase):
    """Plays ``envs`` in turn: each full reset moves on to the next one (round robin).

    Args:
        envs: built envs (e.g. :class:`~mopa_rl.envs.ManiSkillEnv`, or ``TransformedEnv`` over one
            with the demonstrator labeller) with identical specs, batch size and device. The cycle
            env owns them: :meth:`close` closes them all.

    Steps go to the current env's ``_step`` (its transforms included). A partial reset (a
    ``"_reset"`` mask with some entries false, batched GPU envs) continues the current skill: only
    a reset of every sub-env switches. ``reset(seed=...)`` and other keywords reach the env being
    switched to.
    """

    def __init__(self, envs: Sequence[EnvBase]) -> None:
        envs = list(envs)
        if not envs:
            raise ValueError("SkillCycleEnv needs at least one env")
        first = envs[0]
        for i, env in enumerate(envs[1:], start=1):
            _check_same_specs(first, env, i)
        super().__init__(device=first.device, batch_size=first.batch_size)
        self.envs = envs
        self.full_observation_spec = first.full_observation_spec.clone()
        self.full_action_spec = first.full_action_spec.clone()
        self.full_reward_spec = first.full_reward_spec.clone()
        self.full_done_spec = first.full_done_spec.clone()
        self.full_state_spec = first.full_state_spec.clone()
        self.index = 0
        """Which of ``envs`` plays the current episode."""
        self._started = False

    @property
    def current(self) -> EnvBase:
        """The env of the current episode."""
        return self.envs[self.index]

    @property
    def env_ids(self) -> list[str | None]:
        """The held envs' ids, in cycle order."""
        return [getattr(e, "env_id", None) for e in self.envs]

    @property
    def env_id(self) -> str | None:
        """The current env's id."""
        return getattr(self.current, "env_id", None)

    @property
    def task_info_keys(self) -> tuple[str, ...]:
        """The info entries the current skill reports (the others are fillers)."""
        return tuple(getattr(self.current, "task_info_keys", ()))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        full = mask is None or bool(mask.all())
        if full and self._started:
            self.index = (self.index + 1) % len(self.envs)
        self._started = True
        return self.current._reset(tensordict, **kwargs)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.current._step(tensordict)

    def _set_seed(self, seed: int | None) -> None:
        # Distinct seeds per held env: two skills must not draw the same episode sequence.
        for j, env in enumerate(self.envs):
            env.set_seed(None if seed is None else seed + j)

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in getattr(self, "envs", ()):
            if not env.is_closed:
                env.close()
        super().close(raise_if_closed=raise_if_closed)


def _check_same_specs(first: EnvBase, other: EnvBase, index: int) -> None:
    names = getattr(first, "env_id", "env 0"), getattr(other, "env_id", f"env {index}")
    if other.batch_size != first.batch_size or other.device != first.device:
        raise ValueError(
            f"SkillCycleEnv: {names[1]!r} has batch size {tuple(other.batch_size)} on "
            f"{other.device}, {names[0]!r} {tuple(first.batch_size)} on {first.device}"
        )
    for attr in (
        "full_observation_spec",
        "full_action_spec",
        "full_reward_spec",
        "full_done_spec",
        "full_state_spec",
    ):
        a, b = getattr(first, attr), getattr(other, attr)
        if a != b:
            keys_a, keys_b = set(a.keys(True, True)), set(b.keys(True, True))
            raise ValueError(
                f"SkillCycleEnv: the {attr} of {names[1]!r} differs from {names[0]!r}'s "
                f"(keys only in the first: {sorted(map(str, keys_a - keys_b))}, only in the "
                f"other: {sorted(map(str, keys_b - keys_a))}); build every skill env with the "
                "same info_keys (mopa_rl.envs.minihab.info_keys.info_keys_for(skills))"
            )
