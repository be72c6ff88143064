"""A TorchRL transform that labels every state a MiniHAB env returns with the expert's action.

DAgger rolls out another policy and stores, for each visited state, what the expert would have
done. With envs in worker processes (``ParallelEnv``, collectors) the expert must run next to the
simulator; appending :class:`ExpertLabel` to the env does that::

    env = TransformedEnv(make_env("MiniHAB-PickApple-v0", obs_mode="rgb"), ExpertLabel())
    td = env.reset()                 # td["expert_action"]: the label of the first state
    td = env.step(td.set("action", policy(td)))["next"]   # ... and of every next state
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from .demonstrators import MiniHABExpert

__all__ = ["EXPERT_ACTION_KEY", "ExpertLabel"]

#: Where :class:`ExpertLabel` writes the expert's whole-body action ``float32 (B, 11)``.
EXPERT_ACTION_KEY: NestedKey = "expert_action"


class ExpertLabel(Transform):
    """Writes :class:`~.experts.MiniHABExpert`'s action for each reset and step result.

    Args:
        out_key: where the label goes (default ``"expert_action"``).
        coach: label with the coaching expert (see :class:`~.experts_skills.SkillPolicy`).
    """

    def __init__(self, out_key: NestedKey = EXPERT_ACTION_KEY, coach: bool = False) -> None:
        super().__init__(in_keys=[], out_keys=[out_key])
        self.coach = coach
        self._expert: MiniHABExpert | None = None

    def _label(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._expert is None:
            self._expert = MiniHABExpert(self.parent.base_env, coach=self.coach)
        return tensordict.set(self.out_keys[0], self._expert.actions())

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
        return observation_spec
