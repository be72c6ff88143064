"""Qwen3-VL backbone: presets, config checks, loading (transformers' ``Qwen3VLModel``, unmodified).

The policy uses the base ``Qwen3VLModel`` (vision tower + text decoder, no LM head): the actions
read hidden states, never logits. A checkpoint saved by ``Qwen3VLForConditionalGeneration`` loads
into it (transformers strips the ``model.`` prefix and drops ``lm_head``).
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import torch
import torch.nn.functional as F
from transformers import AutoTokenizer, PreTrainedTokenizerBase, Qwen3VLConfig, Qwen3VLModel
from transformers.models.qwen3_vl.modeling_qwen3_vl import (
    Qwen3VLVisionPatchEmbed,
    Qwen3VLVisionRotaryEmbedding,
)

from mopa_rl.models.config import BackboneConfig
from mopa_rl.models.tokenizer import SpecialIds, build_qwen_tokenizer
from mopa_rl.models.vision_attention import use_packed_vision_attention

__all__ = [
    "build_backbone",
    "load_backbone",
    "qwen3vl_2b_config",
    "tiny_qwen3vl_config",
    "validate_qwen3vl_config",
]

_DTYPE = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def _special_kwargs(ids: SpecialIds) -> dict[str, int]:
    return {
        "image_token_id": ids.image_pad,
        "video_token_id": ids.video_pad,
        "vision_start_token_id": ids.vision_start,
        "vision_end_token_id": ids.vision_end,
    }


def tiny_qwen3vl_config(cfg: BackboneConfig, ids: SpecialIds, vocab_size: int) -> Qwen3VLConfig:
    """A CPU-sized Qwen3-VL from the ``tiny`` fields of ``cfg``; validated."""
    rope = {
        "rope_type": "default",
        "rope_theta": cfg.rope_theta,
        "mrope_section": list(cfg.mrope_section),
        "mrope_interleaved": True,
    }
    config = Qwen3VLConfig(
        text_config={
            "vocab_size": vocab_size,
            "hidden_size": cfg.hidden_size,
            "intermediate_size": cfg.intermediate_size,
            "num_hidden_layers": cfg.num_layers,
            "num_attention_heads": cfg.num_heads,
            "num_key_value_heads": cfg.num_kv_heads,
            "head_dim": cfg.head_dim,
            "max_position_embeddings": 32_768,
            "rope_parameters": rope,
        },
        vision_config={
            "depth": cfg.vision_depth,
            "hidden_size": cfg.vision_hidden_size,
            "intermediate_size": cfg.vision_intermediate_size,
            "num_heads": cfg.vision_num_heads,
            "out_hidden_size": cfg.hidden_size,
            "patch_size": cfg.patch_size,
            "spatial_merge_size": cfg.spatial_merge_size,
            "temporal_patch_size": cfg.temporal_patch_size,
            "num_position_embeddings": cfg.vision_position_grid**2,
            "deepstack_visual_indexes": list(cfg.deepstack_indexes),
        },
        **_special_kwargs(ids),
    )
    validate_qwen3vl_config(config)
    return config


def qwen3vl_2b_config() -> Qwen3VLConfig:
    """Qwen3-VL-2B's architecture (text 2048 x 28 layers, 16/8 heads, head_dim 128; vision 1024 x
    24, deepstack [5, 11, 17]; ~2.1B parameters), built in code for random-init benchmarks.

    Values follow the released ``Qwen/Qwen3-VL-2B-Instruct`` config as summarized in
    docs/formats.md section 3; a real checkpoint directory always wins (preset ``qwen3vl-2b``).
    """
    config = Qwen3VLConfig(
        text_config={
            "vocab_size": 151_936,
            "hidden_size": 2048,
            "intermediate_size": 6144,
            "num_hidden_layers": 28,
            "num_attention_heads": 16,
            "num_key_value_heads": 8,
            "head_dim": 128,
            "max_position_embeddings": 262_144,
            "rms_norm_eps": 1e-6,
            "rope_parameters": {
                "rope_type": "default",
                "rope_theta": 5_000_000.0,
                "mrope_section": [24, 20, 20],
                "mrope_interleaved": True,
            },
        },
        vision_config={
            "depth": 24,
            "hidden_size": 1024,
            "intermediate_size": 4096,
            "num_heads": 16,
            "out_hidden_size": 2048,
            "patch_size": 16,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            "num_position_embeddings": 2304,
            "deepstack_visual_indexes": [5, 11, 17],
        },
        image_token_id=151_655,
        video_token_id=151_656,
        vision_start_token_id=151_652,
        vision_end_token_id=151_653,
        tie_word_embeddings=True,
    )
    validate_qwen3vl_config(config)
    return config


def validate_qwen3vl_config(config: Qwen3VLConfig) -> None:
    """Check the invariants transformers does not check; raise ``ValueError`` naming the field."""
    text, vision = config.text_config, config.vision_config
    errors = []
    section = list((text.rope_parameters or {}).get("mrope_section", []))
    half = text.head_dim // 2
    if len(section) != 3 or sum(section) != half:
        errors.append(
            f"text_config.rope_parameters.mrope_section={section} must have 3 entries summing to "
            f"head_dim/2 = {half}"
        )
    elif max(section[1], section[2]) * 3 > half:
        errors.append(
            f"mrope_section={section}: interleaved height/width sections need 3 * section <= {half}"
        )
    bad = [i for i in vision.deepstack_visual_indexes if not 0 <= i < vision.depth]
    if bad:
        errors.append(
            f"vision_config.deepstack_visual_indexes {bad} are beyond the vision depth "
            f"{vision.depth} (valid: 0..{vision.depth - 1})"
        )
    if len(vision.deepstack_visual_indexes) > text.num_hidden_layers:
        errors.append(
            f"{len(vision.deepstack_visual_indexes)} deepstack levels but only "
            f"{text.num_hidden_layers} text layers to add them to"
        )
    if vision.out_hidden_size != text.hidden_size:
        errors.append(
            f"vision_config.out_hidden_size={vision.out_hidden_size} must equal "
            f"text_config.hidden_size={text.hidden_size}"
        )
    if text.num_attention_heads % text.num_key_value_heads:
        errors.append(
            f"text num_attention_heads={text.num_attention_heads} is not a multiple of "
            f"num_key_value_heads={text.num_key_value_heads}"
        )
    if vision.hidden_size % vision.num_heads:
        errors.append(f"vision hidden_size={vision.hidden_size} not divisible by num_heads")
    n_pos = vision.num_position_embeddings
    if n_pos < 1 or math.isqrt(n_pos) ** 2 != n_pos:
        errors.append(f"vision num_position_embeddings={n_pos} must be a positive square")
    for name in (
        "image_token_id",
        "video_token_id",
        "vision_start_token_id",
        "vision_end_token_id",
    ):
        if not 0 <= getattr(config, name) < text.vocab_size:
            errors.append(f"{name}={getattr(config, name)} is outside vocab_size={text.vocab_size}")
    if errors:
        raise ValueError("invalid Qwen3-VL config: " + "; ".join(errors))


def check_tokenizer_matches(config: Qwen3VLConfig, ids: SpecialIds, vocab: int) -> None:
    """The tokenizer's special ids must be the model's, and every id must have an embedding."""
    want = _special_kwargs(ids)
    wrong = {k: (v, getattr(config, k)) for k, v in want.items() if getattr(config, k) != v}
    if wrong:
        raise ValueError(
            f"tokenizer and backbone disagree on special ids (tokenizer, model): {wrong}"
        )
    if vocab > config.text_config.vocab_size:
        raise ValueError(
            f"tokenizer has {vocab} tokens but the backbone embeds only "
            f"{config.text_config.vocab_size}"
        )


def build_backbone(
    config: Qwen3VLConfig, cfg: BackboneConfig, device: torch.device | str | None = None
) -> Qwen3VLModel:
    """A randomly initialized ``Qwen3VLModel`` from ``config``.

    ``device`` defaults to the ambient default device, so ``with torch.device("meta"):`` around
    the whole policy construction allocates nothing and ``with torch.device("cuda"):`` builds
    the backbone directly on the GPU.
    """
    validate_qwen3vl_config(config)
    with torch.device(device) if device is not None else contextlib.nullcontext():
        model = Qwen3VLModel._from_config(
            config, attn_implementation=cfg.attn_implementation, dtype=_DTYPE[cfg.dtype]
        )
    return model


def load_backbone(cfg: BackboneConfig) -> tuple[Qwen3VLModel, PreTrainedTokenizerBase]:
    """Backbone and tokenizer for ``cfg.preset`` (see :data:`~mopa_rl.models.config.BACKBONE_PRESETS`)."""
    if cfg.preset == "qwen3vl-2b":
        path = Path(cfg.pretrained_dir or "")
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"backbone.pretrained_dir={str(path)!r} has no config.json (a local Qwen3-VL "
                "directory is needed; nothing is downloaded)"
            )
        tokenizer = AutoTokenizer.from_pretrained(path)
        model = Qwen3VLModel.from_pretrained(
            path, dtype=_DTYPE[cfg.dtype], attn_implementation=cfg.attn_implementation
        )
        validate_qwen3vl_config(model.config)
    else:
        full_vocab = cfg.preset == "qwen3vl-2b-random"
        tokenizer = build_qwen_tokenizer(None if full_vocab else cfg.vocab_max_rank)
        ids = SpecialIds.from_tokenizer(tokenizer)
        config = (
            qwen3vl_2b_config() if full_vocab else tiny_qwen3vl_config(cfg, ids, len(tokenizer))
        )
        model = build_backbone(config, cfg)
    check_tokenizer_matches(model.config, SpecialIds.from_tokenizer(tokenizer), len(tokenizer))
    configure_training(model, cfg)
    return model, tokenizer


class LinearPatchEmbed(Qwen3VLVisionPatchEmbed):
    """Qwen3-VL's patch embedding computed as the matrix product it is.

    The embedding is a ``Conv3d`` whose stride equals its kernel: each output is the dot product
    of one patch row (``C * t * p * p`` values, in the conv weight's order) with the weights, i.e.
    ``pixel_values @ W.reshape(out, -1).T + b``. On the CPU the conv path (mkldnn ``conv3d`` and its
    backward) took a quarter of a tiny-model training step; the same weights (the module keeps its
    ``proj`` Conv3d and its parameter names) through ``F.linear`` cost a few milliseconds.

    Rows of ``C * p * p`` values are a still frame given once (``ImagePreprocessor(...,
    repeat_frames=False)``): a frame repeated over the temporal patch meets every temporal slice
    of the kernel, so the kernel summed over ``t`` embeds it the same way.
    """

    def forward(self, hidden_states: torch.Tensor) -> torch.Tensor:
        w = self.proj.weight  # (out, C, t, p, p)
        if hidden_states.shape[-1] == w[0, :, 0].numel():  # a still frame, given once
            w = w.sum(dim=2)
        x = hidden_states.to(dtype=w.dtype).reshape(-1, w[0].numel())
        return F.linear(x, w.reshape(w.shape[0], -1), self.proj.bias)


def use_linear_patch_embed(model: Qwen3VLModel) -> None:
    """Switch the vision tower's patch embedding to :class:`LinearPatchEmbed` (same weights)."""
    embed = model.visual.patch_embed
    if type(embed) is Qwen3VLVisionPatchEmbed:
        embed.__class__ = LinearPatchEmbed


class CachedVisionRotaryEmbedding(Qwen3VLVisionRotaryEmbedding):
    """Qwen3-VL's vision rotary embedding, reusing ``(cos, sin)`` for the same position ids.

    The angles depend only on the rotary position ids, which depend only on the image grid;
    :class:`~mopa_rl.models.queries.DualPerceptualStreams` hands the tower the same cached
    position-id tensor for every batch of a shape, so the result of the last few distinct
    tensors is kept, keyed by the tensor object itself (held, so it cannot be freed and its
    address reused) and its in-place version counter. Anything else, and inference tensors (which
    have no version counter), is computed as before.
    """

    _CACHE_SIZE = 4

    def forward(
        self, x: torch.Tensor, position_ids: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        inv = self.inv_freq
        if position_ids.is_inference() or inv.is_inference():
            # Inference tensors keep no version counter, so an in-place change would go unseen.
            return super().forward(x, position_ids)
        cache = self.__dict__.setdefault("_angle_cache", [])
        key = (position_ids._version, inv.data_ptr(), inv.dtype, inv._version, x.device)
        for ids, k, value in cache:
            if ids is position_ids and k == key:
                return value
        value = super().forward(x, position_ids)
        if not torch.is_grad_enabled() or not any(v.requires_grad for v in value):
            cache.insert(0, (position_ids, key, value))
            del cache[self._CACHE_SIZE :]
        return value


def use_cached_vision_rotary(model: Qwen3VLModel) -> None:
    """Switch the vision tower's rotary embedding to :class:`CachedVisionRotaryEmbedding`."""
    rotary = model.visual.rotary_emb
    if type(rotary) is Qwen3VLVisionRotaryEmbedding:
        rotary.__class__ = CachedVisionRotaryEmbedding


def configure_training(model: Qwen3VLModel, cfg: BackboneConfig) -> None:
    """Apply freezing and gradient checkpointing options, compute the patch embedding as a
    matrix product (:class:`LinearPatchEmbed`), reuse the vision rotary angles of a grid
    (:class:`CachedVisionRotaryEmbedding`) and the vision tower's SDPA for all images at once
    (:func:`~mopa_rl.models.vision_attention.use_packed_vision_attention`)."""
    use_linear_patch_embed(model)
    use_cached_vision_rotary(model)
    if cfg.packed_vision_attention:
        use_packed_vision_attention(model)
    if cfg.freeze_backbone:
        model.requires_grad_(False)
    elif cfg.freeze_vision:
        model.visual.requires_grad_(False)
    if cfg.gradient_checkpointing:
        model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
