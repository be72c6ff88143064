"""Structured Mixture-of-Transformers decoder over four streams (Perception2Action Adaptation).

Streams, in this order: ``Q^Manip``, ``Q^Mob`` (projected query-bank states), ``X^man``,
``X^mob`` (state token + action tokens of each branch). Every stream has its own norms,
flow-time modulation, QKV/output projections and feed-forward weights; the four meet in one joint
attention per block whose visibility (rows attend to columns) is

=========  =======  =====  =====  =====
row \\ col  Q^Manip  Q^Mob  X^man  X^mob
=========  =======  =====  =====  =====
Q^Manip    yes      -      yes    -
Q^Mob      -        yes    -      yes
X^man      yes      -      yes    yes
X^mob      -        yes    yes    yes
=========  =======  =====  =====  =====

so each query bank talks only to its matched action stream, the two action streams exchange
information, and there is no direct path Q^Manip - Q^Mob, Q^Manip - X^mob or Q^Mob - X^man.
``no_corresponding_access`` lets each action stream read both banks. The flow time enters every
block through adaLN (shift/scale of each stream's pre-norms, zero-initialized so that training
starts from a plain pre-norm transformer).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from mopa_rl.models.variants import get_variant

__all__ = [
    "STREAMS",
    "MoTBlock",
    "MoTDecoder",
    "StreamLayer",
    "TimestepEmbedding",
    "sinusoidal_embedding",
    "stream_visibility",
]

STREAMS = ("q_manip", "q_mob", "x_man", "x_mob")


def stream_visibility(variant: str = "mopa") -> torch.Tensor:
    """``(4, 4)`` bool: may stream ``row`` attend to stream ``col`` (order :data:`STREAMS`), the
    registered variant's pattern (:meth:`mopa_rl.models.variants.Variant.visibility`)."""
    return get_variant(variant).visibility()


def sinusoidal_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sine/cosine features of flow time ``tau (B,)`` in [0, 1] -> ``(B, dim)``.

    Periods span 4e-3 .. 4 (as in pi0), so both coarse and fine differences in tau are resolved.
    """
    half = dim // 2
    frac = torch.linspace(0.0, 1.0, half, device=tau.device, dtype=torch.float32)
    period = 4e-3 * (4.0 / 4e-3) ** frac
    angle = tau.float()[:, None] * (2 * math.pi / period)[None]
    return torch.cat([angle.sin(), angle.cos()], dim=-1)


class TimestepEmbedding(nn.Module):
    """``tau (B,)`` -> ``(B, width)``: sinusoidal features then an MLP."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.width = width
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        dtype = self.mlp[0].weight.dtype
        return self.mlp(sinusoidal_embedding(tau, self.width).to(dtype))


class _Modulation(nn.Module):
    """adaLN: ``norm(x) * (1 + scale(c)) + shift(c)`` with the flow-time condition ``c (B, W)``."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.norm = nn.RMSNorm(width, eps=1e-6)
        self.proj = nn.Linear(width, 2 * width)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        shift, scale = self.proj(cond).unsqueeze(1).chunk(2, dim=-1)  # (B, 1, W) each
        return self.norm(x) * (1 + scale) + shift


class StreamLayer(nn.Module):
    """One stream's weights in one block.

    With ``update=False`` the stream only offers keys/values (its states pass through the block
    unchanged), so it has no query, output or feed-forward weights.
    """

    def __init__(self, width: int, mlp_ratio: float, update: bool = True) -> None:
        super().__init__()
        self.update = update
        self.attn_in = _Modulation(width)
        self.kv = nn.Linear(width, 2 * width)
        if update:
            hidden = int(width * mlp_ratio)
            self.q = nn.Linear(width, width)
            self.out = nn.Linear(width, width)
            self.mlp_in = _Modulation(width)
            self.mlp = nn.Sequential(
                nn.Linear(width, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, width)
            )

    def finish(self, x: torch.Tensor, attn: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Residual attention output, then the residual feed-forward."""
        x = x + self.out(attn)
        return x + self.mlp(self.mlp_in(x, cond))


class MoTBlock(nn.Module):
    """One decoder block: all four streams' weights and one joint attention.

    Args:
        width: model width ``W``; ``num_heads`` must divide it.
        update_queries: whether the two query streams are updated (``False`` in the last block,
            whose query outputs nothing reads, and in every block of ``no_joint_attention``).
    """

    def __init__(
        self, width: int, num_heads: int, mlp_ratio: float = 4.0, update_queries: bool = True
    ) -> None:
        super().__init__()
        self.num_heads = num_heads
        updates = (update_queries, update_queries, True, True)
        self.streams = nn.ModuleList(StreamLayer(width, mlp_ratio, u) for u in updates)

    def forward(
        self, xs: list[torch.Tensor], cond: torch.Tensor, mask: torch.Tensor
    ) -> list[torch.Tensor]:
        """Args:
            xs: the four streams ``(B, n_s, W)`` in :data:`STREAMS` order.
            cond: flow-time condition ``(B, W)``.
            mask: ``(B or 1, 1, N, N)`` bool over the concatenated tokens (True = may attend).

        Returns:
            the four streams after the block (non-updated streams are returned as given).
        """
        hs = [s.attn_in(x, cond) for s, x in zip(self.streams, xs, strict=True)]
        k, v = torch.cat([s.kv(h) for s, h in zip(self.streams, hs, strict=True)], 1).chunk(2, -1)
        upd = [i for i, s in enumerate(self.streams) if s.update]
        q = torch.cat([self.streams[i].q(hs[i]) for i in upd], dim=1)
        starts = [0]
        for x in xs:
            starts.append(starts[-1] + x.shape[1])
        rows = torch.cat([torch.arange(starts[i], starts[i + 1], device=q.device) for i in upd])
        attn = self._attention(q, k, v, mask[:, :, rows])
        out = list(xs)
        for i, a in zip(upd, attn.split([xs[i].shape[1] for i in upd], dim=1), strict=True):
            out[i] = self.streams[i].finish(xs[i], a, cond)
        return out

    def _attention(
        self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        b, nq, w = q.shape
        h = self.num_heads

        def heads(x: torch.Tensor) -> torch.Tensor:
            return x.view(b, x.shape[1], h, w // h).transpose(1, 2)  # (B, h, n, W/h)

        o = F.scaled_dot_product_attention(heads(q), heads(k), heads(v), attn_mask=mask)
        return o.transpose(1, 2).reshape(b, nq, w)


class MoTDecoder(nn.Module):
    """``L`` :class:`MoTBlock` s plus the flow-time embedding they share.

    Args:
        width, depth, num_heads, mlp_ratio: sizes.
        variant: a registered :class:`~mopa_rl.models.variants.Variant` name: its visibility
            table, and whether the query streams are updated (``no_joint_attention``: fixed in
            every block).
        skip_final_query_update: the last block updates only the action streams.
    """

    def __init__(
        self,
        width: int,
        depth: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        variant: str = "mopa",
        skip_final_query_update: bool = True,
    ) -> None:
        super().__init__()
        self.time_embed = TimestepEmbedding(width)
        joint = get_variant(variant).query_updates
        last = depth - 1
        self.blocks = nn.ModuleList(
            MoTBlock(
                width, num_heads, mlp_ratio, joint and not (skip_final_query_update and i == last)
            )
            for i in range(depth)
        )
        self.register_buffer("visibility", stream_visibility(variant), persistent=False)

    def token_mask(
        self, lengths: list[int], query_pad_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Token-level visibility ``(B or 1, 1, N, N)`` bool from the stream table.

        ``query_pad_mask (B, n_q)`` (True = padding) hides padded query tokens as keys in both
        query streams (they have the same length when it is given).
        """
        device = self.visibility.device
        sid = torch.repeat_interleave(
            torch.arange(4, device=device), torch.tensor(lengths, device=device)
        )
        mask = self.visibility[sid[:, None], sid[None, :]][None, None]  # (1, 1, N, N)
        if query_pad_mask is None:
            return mask
        rest = query_pad_mask.new_zeros(query_pad_mask.shape[0], lengths[2] + lengths[3])
        key_ok = ~torch.cat([query_pad_mask, query_pad_mask, rest], dim=1)  # (B, N)
        return mask & key_ok[:, None, None, :]

    def forward(
        self,
        q_manip: torch.Tensor,
        q_mob: torch.Tensor,
        x_man: torch.Tensor,
        x_mob: torch.Tensor,
        tau: torch.Tensor,
        query_pad_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Run the ``L`` joint updates.

        Args:
            q_manip, q_mob: query streams ``(B, n_q, W)``.
            x_man, x_mob: action streams ``(B, 1 + H, W)`` (state token first).
            tau: flow time ``(B,)``.
            query_pad_mask: optional ``(B, n_q)``, True at padded query tokens.

        Returns:
            ``(Q^Manip, Q^Mob, X^man, X^mob)`` after the last block; with
            ``skip_final_query_update`` the query streams are those of the last block that
            updates them (the final block only reads them).
        """
        xs = [q_manip, q_mob, x_man, x_mob]
        cond = F.silu(self.time_embed(tau))
        mask = self.token_mask([x.shape[1] for x in xs], query_pad_mask)
        for block in self.blocks:
            xs = block(xs, cond, mask)
        return xs[0], xs[1], xs[2], xs[3]
