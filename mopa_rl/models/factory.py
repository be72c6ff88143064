"""Building policies: ``make_policy`` (config -> a new policy) and ``load_policy`` (policy folder ->
the saved policy), a :class:`~mopa_rl.models.policy.MoPAPolicy` or the
:class:`~mopa_rl.models.state_mlp.StateMLPPolicy` baseline, chosen by ``cfg.architecture``."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file
from transformers import AutoTokenizer, PreTrainedTokenizerBase, Qwen3VLConfig, Qwen3VLModel

from mopa_rl.embodiment import Embodiment, get_embodiment
from mopa_rl.models.action_head import Perception2Action
from mopa_rl.models.backbone import build_backbone, configure_training, load_backbone
from mopa_rl.models.checkpoint import (
    BACKBONE_CONFIG,
    TOKENIZER_DIR,
    WEIGHTS,
    read_policy_config,
)
from mopa_rl.models.config import PolicyConfig, to_policy_config
from mopa_rl.models.flow_policy import FlowPolicy
from mopa_rl.models.policy import MoPAPolicy
from mopa_rl.models.queries import DualPerceptualStreams
from mopa_rl.models.state_mlp import StateMLPPolicy
from mopa_rl.normalization import NormStats

__all__ = ["assemble_policy", "load_policy", "make_policy"]

_DTYPE = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def make_policy(
    cfg: PolicyConfig | Mapping[str, Any] | Any,
    norm_stats: Mapping[str, NormStats] | None = None,
    embodiment: Embodiment | str | None = None,
) -> FlowPolicy:
    """Build the policy for ``cfg`` (a :class:`PolicyConfig`, a mapping or a Hydra node).

    Args:
        cfg: policy config; ``cfg.architecture`` picks the model, and for MoPA the backbone preset
            decides how the backbone is made.
        norm_stats: ``{"state": NormStats, "action": NormStats}`` from the data pipeline;
            identity when omitted (e.g. before statistics exist).
        embodiment: overrides ``cfg.embodiment`` (an instance, or a registry name).

    Raises:
        ValueError: ``cfg.state_dim`` is ``None`` and the embodiment declares no state size.
    """
    cfg = to_policy_config(cfg)
    emb = get_embodiment(embodiment if embodiment is not None else cfg.embodiment)
    if cfg.state_dim is None:
        if emb.state_dim is None:
            raise ValueError(
                f"model.state_dim is null and embodiment {emb.name!r} declares no state size; "
                "set model.state_dim (in training it comes from the demos)"
            )
        cfg = dataclasses.replace(cfg, state_dim=emb.state_dim)
    if cfg.architecture == "state_mlp":
        return StateMLPPolicy(cfg, emb, norm_stats)
    backbone, tokenizer = load_backbone(cfg.backbone)
    return assemble_policy(cfg, backbone, tokenizer, emb, norm_stats)


def assemble_policy(
    cfg: PolicyConfig,
    backbone: Qwen3VLModel,
    tokenizer: PreTrainedTokenizerBase,
    embodiment: Embodiment,
    norm_stats: Mapping[str, NormStats] | None = None,
) -> MoPAPolicy:
    """Wire a ready backbone and tokenizer into a policy (used by :func:`make_policy` and loading)."""
    perception = DualPerceptualStreams(
        backbone, tokenizer, cfg.backbone, cfg.variant, cfg.queries_per_bank
    )
    h, w = cfg.image_size
    perception.preprocess.check_size(h, w, what=f"cfg.image_size {[h, w]}")
    head = Perception2Action(
        perception.hidden_size,
        cfg.state_dim,
        embodiment.d_man,
        embodiment.d_mob,
        cfg.chunk_size,
        cfg.decoder,
        cfg.variant,
    )
    dtype = _DTYPE[cfg.backbone.dtype]
    # Normalizers stay float32 (statistics must not be rounded); the networks take cfg's dtype.
    perception.to(dtype)
    head.to(dtype)
    return MoPAPolicy(cfg, perception, head, embodiment, norm_stats)


def load_policy(
    path: str | Path,
    device: torch.device | str | None = None,
    expected: type[FlowPolicy] | None = None,
) -> FlowPolicy:
    """Rebuild the policy saved in folder ``path`` (``FlowPolicy.save``) with its weights (strict).

    Training runs, EMA weights and ``last`` / ``best`` links: :func:`mopa_rl.checkpoints.load_trained_policy`.

    Args:
        path: a policy folder (``config.json``, ``model.safetensors``, for MoPA the backbone
            config and tokenizer).
        device: where to put the policy.
        expected: a class the saved policy must be an instance of.

    Raises:
        TypeError: the folder holds another architecture than ``expected``.
    """
    path = Path(path)
    cfg, embodiment = read_policy_config(path)
    if cfg.architecture == "state_mlp":
        policy: FlowPolicy = StateMLPPolicy(cfg, embodiment)
    else:
        tokenizer = AutoTokenizer.from_pretrained(path / TOKENIZER_DIR)
        config = Qwen3VLConfig.from_json_file(path / BACKBONE_CONFIG)
        backbone = build_backbone(config, cfg.backbone)
        configure_training(backbone, cfg.backbone)
        policy = assemble_policy(cfg, backbone, tokenizer, embodiment)
    if expected is not None and not isinstance(policy, expected):
        raise TypeError(
            f"{path} holds a {type(policy).__name__} (architecture {cfg.architecture!r}), "
            f"not a {expected.__name__}"
        )
    policy.load_state_dict(load_file(path / WEIGHTS), strict=True)
    return policy.to(device) if device is not None else policy
