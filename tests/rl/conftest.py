"""A two-step reaching task whose optimum lies outside the demonstrations (RL tests).

State: a random context ``(B, 3)`` per episode. Action: ``(B, 2)`` per step; each of the episode's
two steps earns ``-|a - target|^2``, and the episode succeeds when both actions land within
``RADIUS`` of ``TARGET``. The demonstrations act around the origin, ``N(0, 0.3^2)`` per dim, so a
flow policy imitating them almost never succeeds; the optimum is ``a = TARGET`` at every step.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from mopa_rl.embodiment import Embodiment
from mopa_rl.keys import STATE_KEY

TARGET = torch.tensor([0.6, -0.6])
RADIUS = 0.25
DEMO_STD = 0.3
STATE_DIM = 3
EPISODE_STEPS = 2

TOY_EMBODIMENT = Embodiment(
    name="toy_reach",
    action_names=("arm", "base"),
    manip_indices=(0,),
    mobile_indices=(1,),
    robot_action_names=("arm", "base"),
    robot_action_source=(0, 1),
)


class ToyReachEnv(EnvBase):
    """``batch`` independent episodes of :data:`EPISODE_STEPS` steps (see the module docstring)."""

    def __init__(self, batch: int, seed: int = 0) -> None:
        super().__init__(batch_size=torch.Size([batch]))
        self.observation_spec = Composite(
            observation=Composite(state=Unbounded((batch, STATE_DIM)), shape=(batch,)),
            shape=(batch,),
        )
        self.action_spec = Bounded(-3.0, 3.0, (batch, 2))
        self.reward_spec = Unbounded((batch, 1))
        self.full_done_spec = Composite(
            done=Bounded(0, 1, (batch, 1), dtype=torch.bool),
            terminated=Bounded(0, 1, (batch, 1), dtype=torch.bool),
            truncated=Bounded(0, 1, (batch, 1), dtype=torch.bool),
            success=Bounded(0, 1, (batch, 1), dtype=torch.bool),
            shape=(batch,),
        )
        self._gen = torch.Generator().manual_seed(seed)
        self._t = torch.zeros(batch, dtype=torch.long)
        self._hits = torch.zeros(batch, dtype=torch.long)
        self._state = torch.zeros(batch, STATE_DIM)

    def _reset(self, tensordict=None, **kwargs):
        mask = None if tensordict is None else tensordict.get("_reset", None)
        fresh = torch.randn(self.batch_size[0], STATE_DIM, generator=self._gen)
        if mask is None:
            mask = torch.ones(self.batch_size[0], dtype=torch.bool)
        mask = mask.reshape(-1)
        self._state = torch.where(mask[:, None], fresh, self._state)
        self._t = torch.where(mask, 0, self._t)
        self._hits = torch.where(mask, 0, self._hits)
        flag = torch.zeros(self.batch_size[0], 1, dtype=torch.bool)
        return TensorDict(
            {
                STATE_KEY: self._state.clone(),
                "done": flag,
                "terminated": flag.clone(),
                "truncated": flag.clone(),
                "success": flag.clone(),
            },
            batch_size=self.batch_size,
        )

    def _step(self, tensordict):
        action = tensordict.get("action")
        dist = (action - TARGET).norm(dim=-1)
        self._hits = self._hits + (dist < RADIUS).long()
        self._t = self._t + 1
        done = (self._t >= EPISODE_STEPS)[:, None]
        success = done & (self._hits >= EPISODE_STEPS)[:, None]
        return TensorDict(
            {
                STATE_KEY: self._state.clone(),
                "reward": -(action - TARGET).square().sum(-1, keepdim=True),
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros_like(done),
                "success": success,
            },
            batch_size=self.batch_size,
        )

    def _set_seed(self, seed):
        self._gen.manual_seed(int(seed or 0))


def _demos(n: int, gen: torch.Generator) -> TensorDict:
    """``n`` demonstration chunks ``(n, H=4, 2)`` around the origin, with random contexts."""
    from mopa_rl.keys import ACTION_CHUNK_KEY

    return TensorDict(
        {
            STATE_KEY: torch.randn(n, STATE_DIM, generator=gen),
            ACTION_CHUNK_KEY: DEMO_STD * torch.randn(n, 4, 2, generator=gen),
        },
        batch_size=[n],
    )


def train_imitation(steps: int = 300, seed: int = 0):
    """A state-only flow policy (width 64) imitating the toy demos (flow matching)."""
    from mopa_rl.keys import ACTION_CHUNK_KEY
    from mopa_rl.models import make_policy
    from mopa_rl.models.config import MLPConfig, PolicyConfig
    from mopa_rl.normalization import NormStats
    from mopa_rl.objectives import CoupledFlowMatchingLoss

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    demos = _demos(4096, gen)

    def stats(x: torch.Tensor) -> NormStats:
        return NormStats(x.mean(0), x.std(0), x.quantile(0.01, 0), x.quantile(0.99, 0))

    cfg = PolicyConfig(
        architecture="state_mlp", state_dim=STATE_DIM, mlp=MLPConfig(width=64, depth=2)
    )
    norm = {
        "state": stats(demos.get(STATE_KEY)),
        "action": stats(demos.get(ACTION_CHUNK_KEY).reshape(-1, 2)),
    }
    policy = make_policy(cfg, norm_stats=norm, embodiment=TOY_EMBODIMENT)
    loss = CoupledFlowMatchingLoss(policy)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    for _ in range(steps):
        idx = torch.randint(0, 4096, (256,), generator=gen)
        out = loss(demos[idx])
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    return policy.eval()


@pytest.fixture(scope="session")
def toy_imitation():
    """The toy task's imitation start (trained once per session; copy before changing it)."""
    return train_imitation()
