"""Dual Perceptual Streams: learned query banks read the shared vision-language tokens P.

The Manip Query and Mobile Query banks are appended after P (``Z = [P, Q^Manip, Q^Mob]``) and
run through the Qwen3-VL text decoder in the same pass as P, under a custom 4D float mask:

- P is causal over its valid tokens and never sees a bank;
- each bank attends to every valid P token and to itself (bidirectionally), never to the other
  bank, so the two banks aggregate the same context through separate paths;
- right-padding of P is encoded in the mask (a 4D mask bypasses the model's own padding logic).

Blocked entries hold ``torch.finfo(dtype).min``, not ``-inf``: exp underflows to exactly 0, so a
blocked token has no influence at all (the tests check bit-identity), and no row can become NaN.
M-RoPE position ids are explicit ``(3, B, T)``: the model's ``get_rope_index`` for P, then
consecutive ids (equal on all three axes, like text) for the query tokens; without them the
``inputs_embeds`` path silently falls back to 1D positions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn
from transformers import PreTrainedTokenizerBase, Qwen3VLModel
from transformers.vision_utils import (
    get_vision_cu_seqlens,
    get_vision_interpolation_indices_and_weights,
    get_vision_position_ids,
)

from mopa_rl.models.backbone import LinearPatchEmbed
from mopa_rl.models.config import BackboneConfig
from mopa_rl.models.preprocessing import ImagePreprocessor
from mopa_rl.models.tokenizer import PromptTokenizer
from mopa_rl.models.variants import get_variant

__all__ = [
    "DualPerceptualStreams",
    "PerceptionOutput",
    "perception_attention_mask",
    "query_position_ids",
]

_MAX_CACHED_LAYOUTS = 4096  # distinct instructions kept (one per skill in practice)


@dataclass
class PerceptionOutput:
    """What the action head reads.

    Attributes:
        manip: Manip Query states ``H^Manip`` ``(B, q, D)`` (``direct_vlm``: P's states).
        mobile: Mobile Query states ``H^Mob`` ``(B, q, D)`` (``shared_query``: the same tensor as
            ``manip``; ``direct_vlm``: P's states).
        pad_mask: ``(B, q)`` True at padded positions, ``None`` when there are none.
        prefix: final hidden states of P ``(B, T_p, D)``.
        prefix_valid: ``(B, T_p)`` True at real (non-padding) P tokens.
    """

    manip: torch.Tensor
    mobile: torch.Tensor
    pad_mask: torch.Tensor | None
    prefix: torch.Tensor
    prefix_valid: torch.Tensor


def perception_attention_mask(
    valid: torch.Tensor, bank_sizes: Sequence[int], dtype: torch.dtype
) -> torch.Tensor:
    """Additive mask for ``Z = [P, bank_0, bank_1, ...]``.

    Args:
        valid: ``(B, T_p)`` bool, True at real P tokens (padding on the right).
        bank_sizes: number of query tokens per bank, in order.
        dtype: the mask's dtype (the backbone's compute dtype).

    Returns:
        ``(B, 1, T, T)`` with ``T = T_p + sum(bank_sizes)``: 0 where row may attend to column,
        ``finfo(dtype).min`` elsewhere.
    """
    b, t_p = valid.shape
    device = valid.device
    group = torch.cat(
        [torch.zeros(t_p, dtype=torch.long, device=device)]
        + [
            torch.full((n,), g + 1, dtype=torch.long, device=device)
            for g, n in enumerate(bank_sizes)
        ]
    )  # (T,) 0 = P, g = bank g
    t = group.numel()
    idx = torch.arange(t, device=device)
    row_p, col_p = (group == 0)[:, None], (group == 0)[None, :]
    causal_p = row_p & col_p & (idx[:, None] >= idx[None, :])
    bank_reads_p = ~row_p & col_p
    same_bank = ~row_p & (group[:, None] == group[None, :])
    key_valid = torch.cat([valid, valid.new_ones(b, t - t_p)], dim=1)  # (B, T)
    allowed = (causal_p | bank_reads_p | same_bank)[None] & key_valid[:, None, :]  # (B, T, T)
    mask = torch.zeros(b, 1, t, t, dtype=dtype, device=device)
    return mask.masked_fill(~allowed[:, None], torch.finfo(dtype).min)


def query_position_ids(prefix_pos: torch.Tensor, valid: torch.Tensor, n_query: int) -> torch.Tensor:
    """Append ``n_query`` consecutive M-RoPE ids after each sample's last P position.

    Args:
        prefix_pos: ``(3, B, T_p)`` from ``get_rope_index``.
        valid: ``(B, T_p)`` bool.

    Returns:
        ``(3, B, T_p + n_query)``.
    """
    last = prefix_pos.masked_fill(~valid[None], -1).amax(dim=(0, 2))  # (B,)
    steps = torch.arange(1, n_query + 1, device=prefix_pos.device)
    q_pos = (last[:, None] + steps[None]).unsqueeze(0).expand(3, -1, -1)  # (3, B, n_query)
    return torch.cat([prefix_pos, q_pos.to(prefix_pos.dtype)], dim=2)


class DualPerceptualStreams(nn.Module):
    """Backbone + query banks: images and instructions -> query-bank hidden states.

    Args:
        backbone: a ``Qwen3VLModel`` (used as is).
        tokenizer: its tokenizer (Qwen3-VL special tokens required).
        cfg: the backbone config (image normalization / resize).
        variant: a registered variant name; its ``banks`` field decides the banks: ``dual``, a
            Manip and a Mobile bank of ``queries_per_bank``; ``shared``, one bank of
            ``2 * queries_per_bank``; ``none``, no bank (P's states are output).
        queries_per_bank: ``q``.
    """

    def __init__(
        self,
        backbone: Qwen3VLModel,
        tokenizer: PreTrainedTokenizerBase,
        cfg: BackboneConfig,
        variant: str,
        queries_per_bank: int,
    ) -> None:
        super().__init__()
        self.backbone = backbone
        self.prompt = PromptTokenizer(tokenizer)
        vision = backbone.config.vision_config
        self.preprocess = ImagePreprocessor(
            patch_size=vision.patch_size,
            merge_size=vision.spatial_merge_size,
            temporal_patch_size=vision.temporal_patch_size,
            mean=cfg.image_mean,
            std=cfg.image_std,
            resize_to=cfg.resize_to,
        )
        self.variant = variant
        width = backbone.config.text_config.hidden_size
        # Same scale as the token embeddings, so queries enter the LLM like ordinary tokens.
        emb = backbone.get_input_embeddings().weight
        std = 0.02 if emb.is_meta else float(emb.detach().float().std())
        self.bank_sizes: tuple[int, ...] = get_variant(variant).bank_sizes(queries_per_bank)
        names = {2: ("manip_queries", "mobile_queries"), 1: ("shared_queries",), 0: ()}
        self.bank_names = names[len(self.bank_sizes)]
        for name, n in zip(self.bank_names, self.bank_sizes, strict=True):
            self.register_parameter(name, nn.Parameter(torch.randn(n, width) * std))
        self._layouts: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
        self._vision_inputs: dict[tuple, dict[str, torch.Tensor]] = {}

    @property
    def hidden_size(self) -> int:
        return self.backbone.config.text_config.hidden_size

    def _layout(
        self, instruction: str, grid: tuple[int, int, int], n_cam: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Prompt ids ``(T_i,)`` and M-RoPE ids ``(3, T_i)`` of one sample, cached per string.

        The layout depends only on the instruction and the (fixed) image grid, so the model's
        ``get_rope_index`` runs once per distinct instruction instead of once per sample and
        step (it loops in Python and reads grid values back from the device).
        """
        key = (instruction, grid, n_cam)
        hit = self._layouts.get(key)
        if hit is None:
            n_tok = grid[1] * grid[2] // self.preprocess.merge_size**2
            ids = torch.tensor([self.prompt.prompt_ids(instruction, [n_tok] * n_cam)])
            pos, _ = self.backbone.get_rope_index(
                ids,
                mm_token_type_ids=(ids == self.prompt.ids.image_pad).int(),
                image_grid_thw=torch.tensor([grid] * n_cam),
            )
            if len(self._layouts) >= _MAX_CACHED_LAYOUTS:
                self._layouts.clear()
            hit = self._layouts[key] = (ids[0], pos[:, 0])
        return hit

    def _precomputed_vision_inputs(
        self, grid: torch.Tensor, n_images: int, grid_row: tuple[int, int, int]
    ) -> dict[str, torch.Tensor]:
        """The vision tower's grid-only tensors, computed once per (image count, grid, device).

        Rotary position ids ``(N gh gw, 2)``, attention boundaries ``(N + 1,)`` and the
        position-embedding interpolation taps depend only on ``grid_thw``; the tower rebuilt them
        every batch (Python loops over the images, a few per cent of a tiny-model step). They are
        built with transformers' own ``vision_utils`` helpers, with the arguments the tower
        passes them, and handed to the model as its documented precomputed ``image_*`` kwargs.
        """
        # Tensors made under inference_mode cannot be saved for backward: never reuse them in
        # (or from) a training step.
        key = (n_images, grid_row, str(grid.device), torch.is_inference_mode_enabled())
        hit = self._vision_inputs.get(key)
        if hit is None:
            visual = self.backbone.visual
            interp_indices, interp_weights = get_vision_interpolation_indices_and_weights(
                grid,
                num_grid_per_side=visual.num_grid_per_side,
                mode=visual.interpolation_mode,
                align_corners=visual.interpolation_align_corners,
                spatial_merge_size=visual.config.spatial_merge_size,
            )
            hit = {
                "image_position_ids": get_vision_position_ids(grid, visual.spatial_merge_size),
                "image_cu_seqlens": get_vision_cu_seqlens(grid),
                "image_interp_indices": interp_indices,
                "image_interp_weights": interp_weights,
            }
            if len(self._vision_inputs) >= 64:  # a few batch sizes in practice
                self._vision_inputs.clear()
            self._vision_inputs[key] = hit
        return hit

    def _prefix(
        self,
        instructions: Sequence[str],
        grid: tuple[int, int, int],
        n_cam: int,
        device: torch.device,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Right-padded ids ``(B, T_p)``, validity ``(B, T_p)`` and M-RoPE ids ``(3, B, T_p)``.

        Rows are written once per distinct instruction (a training batch holds a handful), not
        once per sample: the per-sample loop was a third of a tiny-model forward's operations.
        """
        samples: dict[str, list[int]] = {}
        for i, s in enumerate(instructions):
            samples.setdefault(s, []).append(i)
        layouts = {s: self._layout(s, grid, n_cam) for s in samples}
        b, t_p = len(instructions), max(len(ids) for ids, _ in layouts.values())
        ids = torch.full((b, t_p), self.prompt.ids.pad, dtype=torch.long)
        valid = torch.zeros(b, t_p, dtype=torch.bool)
        pos = torch.zeros(3, b, t_p, dtype=torch.long)
        for s, (row_ids, row_pos) in layouts.items():
            rows, n = torch.tensor(samples[s]), len(row_ids)
            ids[rows, :n], valid[rows, :n] = row_ids, True
            pos[:, rows, :n] = row_pos[:, None, :]
        return ids.to(device), valid.to(device), pos.to(device)

    def forward(
        self, images: Sequence[torch.Tensor], instructions: Sequence[str]
    ) -> PerceptionOutput:
        """One backbone pass over every camera of every sample.

        Args:
            images: one uint8 ``(B, 3, H, W)`` tensor per camera, in prompt order.
            instructions: ``B`` strings.
        """
        b = len(instructions)
        device = self._device()
        stacked = torch.stack(list(images), dim=1).flatten(0, 1).to(device)  # (B * C, 3, H, W)
        # Still frames go in once when the patch embedding folds its temporal kernel for them.
        once = isinstance(self.backbone.visual.patch_embed, LinearPatchEmbed)
        pixel_values, grid = self.preprocess(stacked, repeat_frames=not once)
        size = self.preprocess.output_size(*stacked.shape[-2:])
        grid_row = (1, size[0] // self.preprocess.patch_size, size[1] // self.preprocess.patch_size)
        ids, valid, prefix_pos = self._prefix(instructions, grid_row, len(images), device)
        n_query = sum(self.bank_sizes)
        embeds = self.backbone.get_input_embeddings()(ids)  # (B, T_p, D)
        banks = [getattr(self, n).to(embeds.dtype) for n in self.bank_names]
        if banks:
            embeds = torch.cat([embeds, torch.cat(banks).expand(b, -1, -1)], dim=1)
        # inputs_embeds (not input_ids) because of the query rows; the model still finds the
        # image rows, which hold exactly the <|image_pad|> embedding, and fills them.
        out = self.backbone(
            inputs_embeds=embeds,
            attention_mask=perception_attention_mask(valid, self.bank_sizes, embeds.dtype),
            position_ids=query_position_ids(prefix_pos, valid, n_query),
            pixel_values=pixel_values,
            image_grid_thw=grid,
            use_cache=False,
            **self._precomputed_vision_inputs(grid, stacked.shape[0], grid_row),
        )
        hidden = out.last_hidden_state  # (B, T_p + n_query, D)
        return self._split(hidden, valid)

    def _split(self, hidden: torch.Tensor, valid: torch.Tensor) -> PerceptionOutput:
        t_p = valid.shape[1]
        prefix = hidden[:, :t_p]
        if not self.bank_sizes:  # banks "none" (direct_vlm): both branches read P itself
            return PerceptionOutput(prefix, prefix, ~valid, prefix, valid)
        banks = hidden[:, t_p:].split(list(self.bank_sizes), dim=1)
        manip, mobile = (banks[0], banks[0]) if len(banks) == 1 else banks
        return PerceptionOutput(manip, mobile, None, prefix, valid)

    def _device(self) -> torch.device:
        return self.backbone.get_input_embeddings().weight.device
