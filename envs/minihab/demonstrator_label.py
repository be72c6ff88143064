"""A TorchRL transform that labels every state a MiniHAB env returns with the demonstrator's
action.

DAgger rolls out another policy and stores, for each visited state, what the demonstrator would
have done. With envs in worker processes (``ParallelEnv``, collectors) the demonstrator must run
next to the simulator; appending :class:`DemonstratorLabel` to the env does that::

    env = TransformedEnv(make_env("MiniHAB-PickApple-v0", obs_mode="rgb"), DemonstratorLabel())
    td = env.reset()                 # td["demonstrator_action"]: the label of the first state
    td = env.step(td.set("action", policy(td)))["next"]   # ... and of every next state
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from .demonstrators import MiniHABDemonstrator

__all__ = ["DEMONSTRATOR_ACTION_KEY", "DemonstratorLabel"]

#: Where :class:`DemonstratorLabel` writes the demonstrator's whole-body action ``float32 (B, 11)``.
DEMONSTRATOR_ACTION_KEY: NestedKey = "demonstrator_action"


class DemonstratorLabel(Transform):
    """Writes :class:`~.demonstrators.MiniHABDemonstrator`'s action for each reset and step result.

    Args:
        out_key: where the label goes (default ``"demonstrator_action"``).
        coach: label with the coaching demonstrator (see
            :class:`~.demonstrators.skills.SkillPolicy`).
    """

    def __init__(self, out_key: NestedKey = DEMONSTRATOR_ACTION_KEY, coach: bool = False) -> None:
        super().__init__(in_keys=[], out_keys=[out_key])
        self.coach = coach
        self._demonstrator: MiniHABDemonstrator | None = None

    def _label(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._demonstrator is None:
            self._demonstrator = MiniHABDemonstrator(self.parent.base_env, coach=self.coach)
        return tensordict.set(self.out_keys[0], self._demonstrator.actions())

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
