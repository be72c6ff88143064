"""Typed configuration of the MoPA policy (Hydra structured configs).

``configs/model/*.yaml`` mirror these dataclasses; :func:`register_configs` puts the schema in
Hydra's ConfigStore so a typo in a YAML override fails at start-up. Shape-dependent values
(action split, cameras) come from the :class:`~mopa_rl.embodiment.Embodiment`, not from YAML.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from mopa_rl.models.variants import get_variant

__all__ = [
    "ARCHITECTURES",
    "BACKBONE_PRESETS",
    "BackboneConfig",
    "DecoderConfig",
    "MLPConfig",
    "PolicyConfig",
    "register_configs",
    "to_policy_config",
]

#: ``tiny``: built in code, random init, CPU-sized. ``qwen3vl-2b``: ``from_pretrained`` on a local
#: directory. ``qwen3vl-2b-random``: Qwen3-VL-2B's architecture built in code, random init (GPU
#: benchmarks without weights).
BACKBONE_PRESETS = ("tiny", "qwen3vl-2b", "qwen3vl-2b-random")

#: ``mopa``: the paper's model. ``state_mlp``: a baseline that reads the proprioceptive state only
#: (no images, no language) through an MLP vector field, trained and sampled the same way; it
#: bounds what the state alone gives.
ARCHITECTURES = ("mopa", "state_mlp")
_DTYPES = ("float32", "bfloat16", "float16")
_NORM_MODES = ("meanstd", "quantile", "identity")


@dataclass
class BackboneConfig:
    """The Qwen3-VL backbone. Architecture fields are used by the ``tiny`` preset only."""

    preset: str = "tiny"
    #: local directory with ``config.json``, weights and tokenizer files (``qwen3vl-2b`` only).
    pretrained_dir: str | None = None
    #: parameter dtype of the backbone, query banks and action head (normalizers stay float32).
    dtype: str = "float32"
    attn_implementation: str = "sdpa"
    #: with ``attn_implementation="sdpa"``: the vision tower attends all images in one SDPA call
    #: (:mod:`mopa_rl.models.vision_attention`, the same result) instead of one call per image.
    packed_vision_attention: bool = True
    freeze_vision: bool = False
    freeze_backbone: bool = False
    gradient_checkpointing: bool = False
    #: resize every camera image to this square side before patchifying (bicubic, torch);
    #: ``None`` keeps the camera resolution, which must be a multiple of patch x merge size.
    resize_to: int | None = None
    image_mean: list[float] = field(default_factory=lambda: [0.5, 0.5, 0.5])
    image_std: list[float] = field(default_factory=lambda: [0.5, 0.5, 0.5])
    # -- tiny architecture ------------------------------------------------------------------
    #: keep Qwen's BPE ranks below this (its most frequent merges) for a small embedding table.
    vocab_max_rank: int = 1024
    hidden_size: int = 64
    num_layers: int = 2
    num_heads: int = 4
    num_kv_heads: int = 2
    head_dim: int = 16
    intermediate_size: int = 128
    #: M-RoPE split of head_dim / 2 frequencies into (temporal, height, width).
    mrope_section: list[int] = field(default_factory=lambda: [4, 2, 2])
    rope_theta: float = 5_000_000.0
    vision_depth: int = 2
    vision_hidden_size: int = 32
    vision_num_heads: int = 2
    vision_intermediate_size: int = 64
    #: side of the learned vision position grid (its square is num_position_embeddings).
    vision_position_grid: int = 8
    deepstack_indexes: list[int] = field(default_factory=lambda: [0])
    patch_size: int = 16
    spatial_merge_size: int = 2
    temporal_patch_size: int = 2

    def __post_init__(self) -> None:
        if self.preset not in BACKBONE_PRESETS:
            raise ValueError(
                f"backbone.preset must be one of {BACKBONE_PRESETS}, got {self.preset!r}"
            )
        if self.preset == "qwen3vl-2b" and not self.pretrained_dir:
            raise ValueError(
                "backbone.preset 'qwen3vl-2b' needs backbone.pretrained_dir (a local dir)"
            )
        if self.dtype not in _DTYPES:
            raise ValueError(f"backbone.dtype must be one of {_DTYPES}, got {self.dtype!r}")
        if len(self.image_mean) != 3 or len(self.image_std) != 3:
            raise ValueError("backbone.image_mean and backbone.image_std need 3 entries (RGB)")


@dataclass
class DecoderConfig:
    """The structured Mixture-of-Transformers action decoder."""

    width: int = 64
    depth: int = 2
    num_heads: int = 4
    mlp_ratio: float = 4.0
    #: the last block's query-stream outputs reach no velocity head, so by default that block
    #: computes only their keys/values (no dead weights: DDP needs every parameter used).
    skip_final_query_update: bool = True
    #: ``E_s^k``, the branch state encoders: ``linear`` (one layer) or ``mlp`` (two layers with
    #: a ``4 x width`` hidden layer): the state carries the precise geometry (gripper and object
    #: poses) the arm's corrections are computed from.
    state_encoder: str = "linear"

    def __post_init__(self) -> None:
        if self.state_encoder not in ("linear", "mlp"):
            raise ValueError(
                f"decoder.state_encoder must be 'linear' or 'mlp', got {self.state_encoder!r}"
            )
        if self.width % self.num_heads:
            raise ValueError(
                f"decoder.width ({self.width}) must be divisible by decoder.num_heads ({self.num_heads})"
            )
        if self.depth < 1:
            raise ValueError(f"decoder.depth must be >= 1, got {self.depth}")


@dataclass
class MLPConfig:
    """The ``state_mlp`` baseline's vector field: ``depth`` hidden layers of ``width``."""

    width: int = 512
    depth: int = 3
    #: size of the sinusoidal flow-time embedding fed in beside the state and the chunk.
    time_dim: int = 64

    def __post_init__(self) -> None:
        for name in ("width", "depth", "time_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"mlp.{name} must be >= 1, got {getattr(self, name)}")
        if self.time_dim % 2:
            raise ValueError(f"mlp.time_dim must be even (sin and cos halves), got {self.time_dim}")


@dataclass
class PolicyConfig:
    """Everything :func:`mopa_rl.models.make_policy` needs."""

    #: ``mopa`` or ``state_mlp`` (:data:`ARCHITECTURES`); ``backbone``/``decoder``/``variant`` are
    #: MoPA's, ``mlp`` the baseline's.
    architecture: str = "mopa"
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    mlp: MLPConfig = field(default_factory=MLPConfig)
    #: registry name of the embodiment (``mopa_rl.embodiment``: ``fetch``, ``mopa_dual_arm``, ...):
    #: action split and cameras. In training the demos must be of the same embodiment.
    embodiment: str = "fetch"
    #: cameras the policy reads, in prompt order; ``None`` takes the embodiment's cameras.
    cameras: list[str] | None = None
    #: expected camera image size ``[H, W]`` (every camera).
    image_size: list[int] = field(default_factory=lambda: [128, 128])
    #: proprioceptive state size; ``None``: the demos' in training (``scripts/train.py``), else the
    #: embodiment's ``state_dim`` (:func:`mopa_rl.models.make_policy` resolves it).
    state_dim: int | None = 42
    chunk_size: int = 4
    #: actions executed from each chunk before replanning.
    n_exec: int = 2
    num_inference_steps: int = 4
    queries_per_bank: int = 8
    #: a registered :class:`~mopa_rl.models.variants.Variant` name (the paper's ablations).
    variant: str = "mopa"
    state_norm: str = "meanstd"
    action_norm: str = "meanstd"
    #: floors of the normalizers' scales (state in its own units: m, rad, m/s; actions in the
    #: controller's [-1, 1]): dims the demos barely move would otherwise blow small off-demo
    #: deviations up into huge inputs and targets (see :class:`mopa_rl.normalization.Normalizer`).
    #: Only used when a policy is built from statistics; checkpoints carry their own scales.
    state_norm_min_scale: float = 0.01
    action_norm_min_scale: float = 0.05

    def __post_init__(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise ValueError(
                f"architecture must be one of {ARCHITECTURES}, got {self.architecture!r}"
            )
        get_variant(self.variant)  # raises naming the registered variants
        for name in ("state_norm", "action_norm"):
            if getattr(self, name) not in _NORM_MODES:
                raise ValueError(
                    f"{name} must be one of {_NORM_MODES}, got {getattr(self, name)!r}"
                )
        for name in ("state_norm_min_scale", "action_norm_min_scale"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if len(self.image_size) != 2:
            raise ValueError(f"image_size must be [H, W], got {list(self.image_size)}")
        if not 1 <= self.n_exec <= self.chunk_size:
            raise ValueError(
                f"n_exec must be in [1, chunk_size={self.chunk_size}], got {self.n_exec}"
            )
        for name in ("queries_per_bank", "num_inference_steps", "chunk_size", "state_dim"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (for checkpoints)."""
        from omegaconf import OmegaConf

        return OmegaConf.to_container(OmegaConf.structured(self), resolve=True)  # type: ignore[return-value]


def to_policy_config(cfg: PolicyConfig | Mapping[str, Any] | Any) -> PolicyConfig:
    """A :class:`PolicyConfig` from itself, a mapping or an OmegaConf ``DictConfig``.

    Unknown keys are refused (merged into the structured schema), so typos fail here.
    """
    if isinstance(cfg, PolicyConfig):
        return cfg
    from omegaconf import OmegaConf

    merged = OmegaConf.merge(OmegaConf.structured(PolicyConfig), cfg)
    return OmegaConf.to_object(merged)  # type: ignore[return-value]


def register_configs() -> None:
    """Store the schema as ``model/mopa_schema`` (the YAML presets extend it)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="model", name="mopa_schema", node=PolicyConfig)
