"""A state-only flow-matching baseline (``model=state_mlp``): no images, no language.

The vector field is an MLP over ``[normalized state (d_s), A_tau^man and A_tau^mob flattened
(H (d_man + d_mob)), sinusoidal tau embedding]``; it predicts both branches' velocities at once.
Trained by the same :class:`~mopa_rl.objectives.CoupledFlowMatchingLoss`, sampled by the same Euler
integration and executed by the same chunk executor as MoPA, so a row of this model in a table
measures what the 42-D state alone gives on the same demos, seeds and evaluation.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from mopa_rl.embodiment import Embodiment
from mopa_rl.keys import STATE_KEY
from mopa_rl.models.config import PolicyConfig
from mopa_rl.models.flow_policy import NORM_STATE_KEY, FlowPolicy
from mopa_rl.models.mot import sinusoidal_embedding
from mopa_rl.normalization import NormStats

__all__ = ["StateMLPPolicy"]


class StateMLPPolicy(FlowPolicy):
    """Flow matching on the proprioceptive state alone (see the module docstring).

    Args:
        cfg: the policy config (``architecture="state_mlp"``; ``cfg.mlp`` sizes the field).
        embodiment: action split.
        norm_stats: ``{"state": NormStats, "action": NormStats}`` (identity when ``None``).
    """

    def __init__(
        self,
        cfg: PolicyConfig,
        embodiment: Embodiment,
        norm_stats: Mapping[str, NormStats] | None = None,
    ) -> None:
        super().__init__(cfg, embodiment, norm_stats)
        self.cameras: tuple[str, ...] = ()
        self.in_keys = [STATE_KEY]
        m, h = cfg.mlp, cfg.chunk_size
        self.time_dim = m.time_dim
        layers: list[nn.Module] = []
        width_in = cfg.state_dim + h * embodiment.action_dim + m.time_dim
        for _ in range(m.depth):
            layers += [nn.Linear(width_in, m.width), nn.SiLU()]
            width_in = m.width
        layers.append(nn.Linear(width_in, h * embodiment.action_dim))
        self.field = nn.Sequential(*layers)

    def encode(self, tensordict: TensorDictBase) -> TensorDict:
        """The normalized state ``(B, d_s)``: all the field is conditioned on."""
        self._check_batch(tensordict)
        state = self.state_normalizer(self._state(tensordict))
        return TensorDict({NORM_STATE_KEY: state}, batch_size=[state.shape[0]], device=self.device)

    def velocity(
        self, cond: TensorDictBase, a_man: torch.Tensor, a_mob: torch.Tensor, tau: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Both branches' velocities ``(B, H, d_man)``, ``(B, H, d_mob)`` from one MLP pass."""
        b, h = a_man.shape[:2]
        chunk = self.embodiment.merge(a_man, a_mob)  # (B, H, A)
        t = sinusoidal_embedding(tau.to(torch.float32), self.time_dim)  # (B, time_dim)
        x = torch.cat([cond.get(NORM_STATE_KEY), chunk.reshape(b, -1), t], dim=-1)
        u = self.field(x).reshape(b, h, -1)  # (B, H, A)
        u_man, u_mob = self.embodiment.split(u)
        return u_man.float(), u_mob.float()
