"""The RL view of a MiniHAB skill: one decision per replanning step, rewards per env step.

A flow policy decides a chunk and executes its first ``n_exec`` actions before it looks again, so
RL's decision is that replanning step. :class:`ChunkStep` (TorchRL's ``MultiAction``) plays the
``n_exec`` actions of :data:`~mopa_rl.rl.actor.EXEC_CHUNK_KEY` in the base env, stops early where
an episode ends, and returns the discounted sum ``sum_i gamma^i r_i`` of the steps it played, so
that with ``gamma^n_exec`` per decision the return is the per-env-step discounted one. It also
tells a ``render_on_demand`` env to render only the last step's observation (the only one the
policy reads).

:class:`SkillReward` (applied per env step, before the chunk is summed) chooses the reward:

- ``"sparse"``: ``success_bonus`` on the step the skill succeeds (the episode then ends);
- ``"dense"``: MiniHAB's staged reward normalized to [0, 1] (1 on success), plus the bonus;
- ``"shaped"``: potential-based shaping with that reward as potential ``phi``:
  ``gamma phi(s') (1 - terminated) - phi(s) + success_bonus * success`` (Ng et al., 1999). The
  sparse task's optimal policies are unchanged, yet every step is credited with its progress;
  plain ``"dense"`` can pay more for hovering near success than for finishing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import MultiAction, Transform

from mopa_rl.keys import ACTION_KEY, OBSERVE_NEXT_KEY, REWARD_KEY, SUCCESS_KEY, TERMINATED_KEY
from mopa_rl.online.collection import EnvFactory

from .actor import EXEC_CHUNK_KEY

__all__ = ["REWARDS", "ChunkStep", "RLEnvFactory", "SkillReward"]

REWARDS = ("sparse", "dense", "shaped")


class ChunkStep(MultiAction):
    """Play a decision's ``n_exec`` actions; reward ``sum_i gamma^i r_i`` over the played steps.

    Args:
        gamma: the per-env-step discount used inside the chunk.
        chunk_key: where the policy writes the actions ``(B, n_exec, A)``.
        action_key: the base env's one-step action.
    """

    def __init__(
        self,
        gamma: float = 1.0,
        chunk_key: Any = EXEC_CHUNK_KEY,
        action_key: Any = ACTION_KEY,
    ) -> None:
        super().__init__(action_key=action_key, chunk_key=chunk_key, reward_aggregation="sum")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        self.gamma = gamma
        self._index = 0

    def _write_chunk_action(self, td, index, global_idx, active, *, actions):
        self._index = index  # the step whose reward _accumulate_rewards adds next
        td = super()._write_chunk_action(td, index, global_idx, active, actions=actions)
        if OBSERVE_NEXT_KEY in self.parent.full_state_spec.keys(True):
            # Only the observation after the chunk's last action is read by the policy.
            last = torch.full((*td.shape, 1), index == len(actions) - 1, device=td.device)
            td.set(OBSERVE_NEXT_KEY, last)
        return td

    def _accumulate_rewards(self, next_td, active, global_idx):
        if self.gamma != 1.0 and self._index:
            scale = self.gamma**self._index
            next_td = next_td.clone(False)
            for key in self.parent.reward_keys:
                next_td.set(key, next_td.get(key) * scale)
        super()._accumulate_rewards(next_td, active, global_idx)


class SkillReward(Transform):
    """Rewrite the base env's normalized dense reward as ``mode`` (see the module docstring).

    Args:
        mode: ``"sparse"``, ``"dense"`` or ``"shaped"``.
        gamma: the per-env-step discount (``"shaped"``).
        success_bonus: added on success steps.
    """

    def __init__(self, mode: str = "shaped", gamma: float = 0.99, success_bonus: float = 1.0):
        super().__init__(in_keys=[], out_keys=[])
        if mode not in REWARDS:
            raise ValueError(f"reward must be one of {list(REWARDS)}, got {mode!r}")
        self.mode, self.gamma, self.success_bonus = mode, gamma, success_bonus
        self._phi: torch.Tensor | None = None

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        shape = (*tensordict_reset.batch_size, 1)
        if self._phi is None or mask is None or self._phi.shape != shape:
            self._phi = torch.zeros(shape, device=tensordict_reset.device)
        else:
            self._phi = torch.where(mask.reshape(shape), 0.0, self._phi)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        phi = next_tensordict.get(REWARD_KEY).float()
        success = next_tensordict.get(SUCCESS_KEY).reshape(phi.shape).float()
        bonus = self.success_bonus * success
        if self.mode == "sparse":
            reward = bonus
        elif self.mode == "dense":
            reward = phi + bonus
        else:
            if self._phi is None or self._phi.shape != phi.shape:
                self._phi = torch.zeros_like(phi)
            ended = next_tensordict.get(TERMINATED_KEY).reshape(phi.shape)
            reward = self.gamma * phi * (~ended).float() - self._phi + bonus
            self._phi = phi
        return next_tensordict.set(REWARD_KEY, reward)


@dataclass(frozen=True)
class RLEnvFactory:
    """Picklable constructor of one RL env slot (spawned collector workers call it).

    ``slot`` is the skill's :class:`~mopa_rl.online.collection.EnvFactory` (made here with the
    normalized dense reward, rendering on demand, no demonstrator labels).
    """

    slot: EnvFactory
    gamma: float = 0.99
    reward: str = "shaped"
    success_bonus: float = 1.0

    def __call__(self) -> Any:
        env = self.slot()
        env.append_transform(SkillReward(self.reward, self.gamma, self.success_bonus))
        env.append_transform(ChunkStep(self.gamma))
        return env
