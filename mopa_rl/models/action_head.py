"""The joint action head ``G_psi``: projectors, branch encoders, MoT decoder, velocity heads.

For each velocity evaluation (paper Eqs. 3-5 and 7):

- query streams start from ``Phi^q(H^q)`` (re-initialized every evaluation, never carried over);
- branch ``k`` starts from ``[E_s^k(s) + e_s^k, E_a^k(A_tau^k, tau) + E_pos^k]`` (1 + H tokens);
- the decoder runs its L joint blocks; the action tokens of ``X^k`` give ``U_hat^k (B, H, d_k)``.
"""

from __future__ import annotations

import torch
from torch import nn

from mopa_rl.models.config import DecoderConfig
from mopa_rl.models.mot import MoTDecoder, sinusoidal_embedding

__all__ = ["ActionEncoder", "Perception2Action"]

BRANCHES = ("man", "mob")


class ActionEncoder(nn.Module):
    """``E_a^k(A_tau, tau) + E_pos^k``: ``(B, H, d_k)``, ``(B,)`` -> ``(B, H, W)``.

    The flow time is mixed into every action token (pi0-style MLP over [action, time]).
    """

    def __init__(self, action_dim: int, width: int, chunk_size: int) -> None:
        super().__init__()
        self.width = width
        self.action_in = nn.Linear(action_dim, width)
        self.mix = nn.Sequential(nn.Linear(2 * width, width), nn.SiLU(), nn.Linear(width, width))
        self.pos = nn.Parameter(torch.randn(chunk_size, width) * 0.02)

    def forward(self, actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        a = self.action_in(actions)  # (B, H, W)
        t = sinusoidal_embedding(tau, self.width).to(a.dtype)[:, None].expand_as(a)
        return self.mix(torch.cat([a, t], dim=-1)) + self.pos


def _state_encoder(kind: str, state_dim: int, width: int) -> nn.Module:
    """``E_s^k``: normalized state ``(B, d_s)`` -> ``(B, W)``."""
    if kind == "linear":
        return nn.Linear(state_dim, width)
    return nn.Sequential(nn.Linear(state_dim, 4 * width), nn.SiLU(), nn.Linear(4 * width, width))


def _projector(in_dim: int, width: int) -> nn.Module:
    """``Phi^q``: VLM width -> decoder width (two-layer MLP, as VLM connectors usually are)."""
    return nn.Sequential(
        nn.Linear(in_dim, width), nn.GELU(approximate="tanh"), nn.Linear(width, width)
    )


class Perception2Action(nn.Module):
    """Branch-specific projectors/encoders/heads around a :class:`MoTDecoder`.

    Args:
        vlm_width: hidden size ``D`` of the query states.
        state_dim: proprioceptive state size ``d_s``.
        d_man, d_mob: branch action sizes.
        chunk_size: ``H``.
        cfg: decoder sizes.
        variant: forwarded to the decoder (visibility / query updates).
    """

    def __init__(
        self,
        vlm_width: int,
        state_dim: int,
        d_man: int,
        d_mob: int,
        chunk_size: int,
        cfg: DecoderConfig,
        variant: str = "mopa",
    ) -> None:
        super().__init__()
        w = cfg.width
        self.state_dim = state_dim
        self.chunk_size = chunk_size
        dims = {"man": d_man, "mob": d_mob}
        self.phi = nn.ModuleDict({k: _projector(vlm_width, w) for k in BRANCHES})
        self.state_enc = nn.ModuleDict(
            {k: _state_encoder(cfg.state_encoder, state_dim, w) for k in BRANCHES}
        )
        self.state_type = nn.ParameterDict(
            {k: nn.Parameter(torch.randn(w) * 0.02) for k in BRANCHES}
        )
        self.action_enc = nn.ModuleDict(
            {k: ActionEncoder(dims[k], w, chunk_size) for k in BRANCHES}
        )
        self.decoder = MoTDecoder(
            w, cfg.depth, cfg.num_heads, cfg.mlp_ratio, variant, cfg.skip_final_query_update
        )
        self.head = nn.ModuleDict(
            {k: nn.Sequential(nn.RMSNorm(w, eps=1e-6), nn.Linear(w, dims[k])) for k in BRANCHES}
        )

    def _branch_tokens(
        self, k: str, state: torch.Tensor, actions: torch.Tensor, tau: torch.Tensor
    ) -> torch.Tensor:
        s = self.state_enc[k](state) + self.state_type[k]  # (B, W)
        return torch.cat([s[:, None], self.action_enc[k](actions, tau)], dim=1)  # (B, 1 + H, W)

    def forward(
        self,
        h_manip: torch.Tensor,
        h_mob: torch.Tensor,
        state: torch.Tensor,
        a_man: torch.Tensor,
        a_mob: torch.Tensor,
        tau: torch.Tensor,
        query_pad_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Velocities of both branches from the same pair ``(A_tau^man, A_tau^mob)``.

        Args:
            h_manip, h_mob: query-bank states ``(B, n_q, D)``.
            state: normalized state ``(B, d_s)``.
            a_man, a_mob: ``(B, H, d_man)``, ``(B, H, d_mob)`` at flow time ``tau (B,)``.
            query_pad_mask: ``(B, n_q)`` True at padded query positions (``direct_vlm``).

        Returns:
            ``U_hat^man (B, H, d_man)``, ``U_hat^mob (B, H, d_mob)`` in float32.
        """
        dtype = self.head["man"][1].weight.dtype
        state, tau = state.to(dtype), tau.to(torch.float32)
        q_manip = self.phi["man"](h_manip.to(dtype))
        q_mob = self.phi["mob"](h_mob.to(dtype))
        x_man = self._branch_tokens("man", state, a_man.to(dtype), tau)
        x_mob = self._branch_tokens("mob", state, a_mob.to(dtype), tau)
        _, _, x_man, x_mob = self.decoder(q_manip, q_mob, x_man, x_mob, tau, query_pad_mask)
        u_man = self.head["man"](x_man[:, 1:])
        u_mob = self.head["mob"](x_mob[:, 1:])
        return u_man.float(), u_mob.float()
