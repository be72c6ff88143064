"""Batched attention for the Qwen3-VL vision tower: one SDPA call for all images of a batch.

Why: with ``attn_implementation="sdpa"``, ``Qwen3VLVisionAttention`` splits the packed patch
sequence at ``cu_seqlens`` and calls SDPA once per image and layer: at batch 64 with two cameras
that is 256 small calls per forward (and as many backward), about a sixth of a tiny-model training
step on CPU. Its flash-attention path instead hands the whole packed sequence and ``cu_seqlens``
to the attention function in one call. :func:`use_packed_vision_attention` registers
:func:`packed_sdpa_attention` through transformers' public ``AttentionInterface`` under a name
that selects that path (the vision attention tests for ``"flash"`` in the name), and sets it on
the vision config only; the language model keeps SDPA.

The function computes exactly what the per-image loop computes: images of equal patch count (the
case for every MoPA batch: fixed camera resolution) become the batch dimension of one SDPA call;
unequal lengths fall back to one call with a block-diagonal mask.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from transformers import AttentionInterface

__all__ = [
    "PACKED_VISION_ATTENTION",
    "packed_sdpa_attention",
    "set_text_attn_implementation",
    "use_packed_vision_attention",
]

#: The registered name; it must contain "flash" for Qwen3-VL's vision attention to pass
#: ``cu_seqlens`` in one call rather than loop over images.
PACKED_VISION_ATTENTION = "mopa_packed_sdpa_flash_varlen"


def packed_sdpa_attention(
    module: torch.nn.Module,
    query: torch.Tensor,
    key: torch.Tensor,
    value: torch.Tensor,
    attention_mask: torch.Tensor | None = None,
    scaling: float | None = None,
    dropout: float = 0.0,
    cu_seq_lens_q: torch.Tensor | None = None,
    cu_seq_lens_k: torch.Tensor | None = None,
    is_causal: bool = False,
    **kwargs: Any,
) -> tuple[torch.Tensor, None]:
    """Bidirectional attention within each packed sequence.

    Args:
        query, key, value: ``(1, heads, T, head_dim)``, the sequences of all images packed along T.
        cu_seq_lens_q / cu_seq_lens_k: ``(n + 1,)`` cumulative sequence boundaries (equal for q, k).

    Returns:
        ``((1, T, heads, head_dim), None)``, the layout transformers' attention functions return.
    """
    if is_causal or attention_mask is not None:
        raise ValueError("packed_sdpa_attention is for the vision tower: no mask, not causal")
    cu = cu_seq_lens_q if cu_seq_lens_q is not None else cu_seq_lens_k
    if cu is None or query.shape[0] != 1:
        raise ValueError("packed_sdpa_attention needs cu_seq_lens_q and a packed batch of 1")
    _, heads, total, dim = query.shape
    lengths = (cu[1:] - cu[:-1]).tolist()
    if len(set(lengths)) == 1:
        n, length = len(lengths), lengths[0]

        def split(x: torch.Tensor) -> torch.Tensor:  # (1, h, n*L, d) -> (n, h, L, d)
            return x[0].unflatten(1, (n, length)).transpose(0, 1)

        out = F.scaled_dot_product_attention(
            split(query), split(key), split(value), dropout_p=dropout, scale=scaling
        )  # (n, h, L, d)
        return out.transpose(1, 2).reshape(1, total, heads, dim), None
    seq = torch.repeat_interleave(
        torch.arange(len(lengths), device=query.device),
        torch.as_tensor(lengths, device=query.device),
    )
    mask = seq[:, None] == seq[None, :]  # (T, T) block diagonal
    out = F.scaled_dot_product_attention(
        query, key, value, attn_mask=mask, dropout_p=dropout, scale=scaling
    )
    return out.transpose(1, 2).contiguous(), None


AttentionInterface.register(PACKED_VISION_ATTENTION, packed_sdpa_attention)


def use_packed_vision_attention(model: torch.nn.Module) -> None:
    """Switch a ``Qwen3VLModel``'s vision tower from per-image SDPA to :func:`packed_sdpa_attention`
    (in place; a model whose vision tower uses another implementation, e.g. flash attention on a
    GPU, is left alone)."""
    vision = model.config.vision_config
    if vision._attn_implementation == "sdpa":
        vision._attn_implementation = PACKED_VISION_ATTENTION


def set_text_attn_implementation(model: torch.nn.Module, implementation: str) -> None:
    """``model.set_attn_implementation({"text_config": implementation})`` for a model whose vision
    tower may use the packed attention: transformers re-validates every sub-config's name and
    would look for a flash-attention kernel behind it, so the vision tower is shown as SDPA during
    the call and restored after it."""
    vision = model.config.vision_config
    current = vision._attn_implementation
    if current == PACKED_VISION_ATTENTION:
        vision._attn_implementation = "sdpa"
    try:
        model.set_attn_implementation({"text_config": implementation})
    finally:
        vision._attn_implementation = current
