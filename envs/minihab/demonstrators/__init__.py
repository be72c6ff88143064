"""Privileged MiniHAB scripted demonstrators as TensorDict modules:
``make_demonstrator(env)(td)["action"]``.

The demonstrator reads the simulator state of the env it was made for (base pose, joints, object
and goal poses, the grasp check) at call time and writes the 11-D whole-body action ``(B, 11)`` for
that state. It keeps no memory between calls, so it labels whatever state the env is in, whoever
drove it there (DAgger). It does not read the input tensordict's observations; call it on the
env's current step.

How it acts (see :mod:`.skills`): base navigation to a stand pose facing the fixture edge
(:mod:`.nav`) with the arm pre-shaping in the final standing frame; top-down grasp and place
with closed-form IK checked on the URDF chain by pytorch_kinematics (:mod:`.kinematics`); joint
feedback toward the IK targets every step (:mod:`.arm`).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from mopa_rl.keys import ACTION_KEY

from ..env import MiniHABEnv
from .skills import SkillPolicy
from .state import snapshot

__all__ = ["MiniHABDemonstrator", "make_demonstrator"]


class MiniHABDemonstrator(TensorDictModuleBase):
    """Feedback demonstrator for a MiniHAB env built by :func:`mopa_rl.envs.make_env`.

    Args:
        env: a :class:`~mopa_rl.envs.ManiSkillEnv` over a MiniHAB skill.
        coach: label a learner's states rather than demonstrate (see
            :class:`~.skills.SkillPolicy`): DAgger's labeller.

    ``forward(td)`` sets ``td["action"]``: float32 ``(B, 11)`` in [-1, 1] for the env's current state.
    """

    in_keys: ClassVar[list] = []  # reads the simulator, not the tensordict
    out_keys: ClassVar[list] = [ACTION_KEY]

    def __init__(self, env, coach: bool = False) -> None:
        super().__init__()
        base = getattr(getattr(env, "gym_env", None), "unwrapped", None)
        if not isinstance(base, MiniHABEnv):
            raise TypeError(
                "make_demonstrator needs a ManiSkillEnv over a MiniHAB skill (mopa_rl.envs.make_env("
                f"'MiniHAB-...')), got {type(env).__name__} wrapping {type(base).__name__}"
            )
        self.env = env
        self.policy = SkillPolicy(coach=coach)

    @property
    def sim(self) -> MiniHABEnv:
        """The unwrapped ManiSkill env (read fresh: the scene is rebuilt on resets)."""
        return self.env.gym_env.unwrapped

    def actions(self) -> torch.Tensor:
        """Demonstrator actions ``(B, 11)`` float32 for the env's current state."""
        sim = self.sim
        rows = [self.policy(snapshot(sim, i)) for i in range(sim.num_envs)]
        return torch.as_tensor(np.stack(rows), dtype=torch.float32, device=self.env.device)

    def phases(self) -> list[str]:
        """The phase each sub-env's action comes from in the current state (``"drive"``,
        ``"descend"``, ``"lift"``, ...: :meth:`~.skills.SkillPolicy.decide`)."""
        sim = self.sim
        return [self.policy.decide(snapshot(sim, i)).phase for i in range(sim.num_envs)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.actions()
        if tensordict.batch_size != action.shape[:1]:
            raise ValueError(
                f"demonstrator for {self.env.env_id!r}: tensordict batch size {tuple(tensordict.batch_size)} "
                f"does not match the env's {tuple(action.shape[:1])}"
            )
        tensordict.set(ACTION_KEY, action)
        return tensordict


def make_demonstrator(env, coach: bool = False) -> MiniHABDemonstrator:
    """The privileged demonstrator of a MiniHAB env made by :func:`mopa_rl.envs.make_env`
    (``coach``: DAgger's labeller, see :class:`~.skills.SkillPolicy`)."""
    return MiniHABDemonstrator(env, coach=coach)
