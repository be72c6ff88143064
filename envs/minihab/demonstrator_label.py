"""A TorchRL transform that labels every state a MiniHAB env returns with the demonstrator's
action, and optionally with its next ``H`` actions from that state (a chunk-consistent label).

DAgger rolls out another policy and stores, for each visited state, what the demonstrator would
have done. With envs in worker processes (``ParallelEnv``, collectors) the demonstrator must run
next to the simulator; appending :class:`DemonstratorLabel` to the env does that::

    env = TransformedEnv(make_env("MiniHAB-PickApple-v0", obs_mode="rgb"), DemonstratorLabel())
    td = env.reset()                 # td["demonstrator_action"]: the label of the first state
    td = env.step(td.set("action", policy(td)))["next"]   # ... and of every next state

One-step labels make a training chunk out of the labels of the states the *learner* visited
next, a sequence no demonstrator produced. With ``horizon=H`` the transform also writes what the
demonstrator itself does over the next ``H`` steps from the visited state, played in a state-mode
twin env restored to that state (:class:`~.twin.DemonstratorTwin`); the env the policy drives is
only read, so its episode goes on bit for bit as without the label.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.transforms import Transform

from mopa_rl.keys import DEMONSTRATOR_CHUNK_KEY, DEMONSTRATOR_CHUNK_STEPS_KEY

from ..sim_state import save_state
from .demonstrators import MiniHABDemonstrator

__all__ = [
    "DEMONSTRATOR_ACTION_KEY",
    "DEMONSTRATOR_CHUNK_KEY",
    "DEMONSTRATOR_CHUNK_STEPS_KEY",
    "DemonstratorLabel",
]

#: Where :class:`DemonstratorLabel` writes the demonstrator's whole-body action ``float32 (B, 11)``.
DEMONSTRATOR_ACTION_KEY: NestedKey = "demonstrator_action"


class DemonstratorLabel(Transform):
    """Writes :class:`~.demonstrators.MiniHABDemonstrator`'s action for each reset and step result.

    Args:
        out_key: where the one-step label goes (default ``"demonstrator_action"``).
        coach: label with the coaching demonstrator (see
            :class:`~.demonstrators.skills.SkillPolicy`).
        horizon: also write the demonstrator's ``horizon``-step play-out from each state
            (:data:`DEMONSTRATOR_CHUNK_KEY`, :data:`DEMONSTRATOR_CHUNK_STEPS_KEY`); 1: one-step
            labels only. A play-out costs one scene reset and ``horizon`` state-mode steps.
    """

    def __init__(
        self, out_key: NestedKey = DEMONSTRATOR_ACTION_KEY, coach: bool = False, horizon: int = 1
    ) -> None:
        if horizon < 1:
            raise ValueError(f"DemonstratorLabel: horizon must be >= 1, got {horizon}")
        out_keys = [out_key]
        if horizon > 1:
            out_keys += [DEMONSTRATOR_CHUNK_KEY, DEMONSTRATOR_CHUNK_STEPS_KEY]
        super().__init__(in_keys=[], out_keys=out_keys)
        self.coach = coach
        self.horizon = horizon
        self._demonstrator: MiniHABDemonstrator | None = None
        self._twin = None

    def _label(self, tensordict: TensorDictBase) -> TensorDictBase:
        base = self.parent.base_env
        if self._demonstrator is None:
            self._demonstrator = MiniHABDemonstrator(base, coach=self.coach)
        tensordict.set(self.out_keys[0], self._demonstrator.actions())
        if self.horizon > 1:
            out = self._twin_of(base).play(save_state(base), self.horizon, until_done=False)
            tensordict.set(DEMONSTRATOR_CHUNK_KEY, out.actions.to(base.device))
            tensordict.set(DEMONSTRATOR_CHUNK_STEPS_KEY, out.steps.to(base.device))
        return tensordict

    def _twin_of(self, base: Any) -> Any:
        if self._twin is None:
            from .twin import DemonstratorTwin

            self._twin = DemonstratorTwin(
                base.env_id,
                num_envs=base.num_envs,
                max_episode_steps=base.max_episode_steps,
                coach=self.coach,
            )
        return self._twin

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._label(next_tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._label(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        base = self.parent.base_env
        shape = (*observation_spec.shape, base.embodiment.action_dim)
        observation_spec[self.out_keys[0]] = Bounded(-1.0, 1.0, shape=shape, device=base.device)
        if self.horizon > 1:
            chunk = (*observation_spec.shape, self.horizon, base.embodiment.action_dim)
            observation_spec[DEMONSTRATOR_CHUNK_KEY] = Bounded(
                -1.0, 1.0, shape=chunk, device=base.device
            )
            observation_spec[DEMONSTRATOR_CHUNK_STEPS_KEY] = Unbounded(
                shape=observation_spec.shape, dtype=torch.int64, device=base.device
            )
        return observation_spec

    def close(self) -> None:
        if self._twin is not None:
            self._twin.close()
            self._twin = None
