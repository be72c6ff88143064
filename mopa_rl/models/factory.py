"""``make_policy``: config -> a policy (:class:`~mopa_rl.models.policy.MoPAPolicy`, or the
:class:`~mopa_rl.models.state_mlp.StateMLPPolicy` baseline), chosen by ``cfg.architecture``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from transformers import PreTrainedTokenizerBase, Qwen3VLModel

from mopa_rl.embodiment import Embodiment, get_embodiment
from mopa_rl.models.action_head import Perception2Action
from mopa_rl.models.backbone import load_backbone
from mopa_rl.models.config import PolicyConfig, to_policy_config
from mopa_rl.models.flow_policy import FlowPolicy
from mopa_rl.models.policy import MoPAPolicy
from mopa_rl.models.queries import DualPerceptualStreams
from mopa_rl.models.state_mlp import StateMLPPolicy
from mopa_rl.normalization import NormStats

__all__ = ["assemble_policy", "make_policy"]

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
    """
    cfg = to_policy_config(cfg)
    emb = get_embodiment(embodiment if embodiment is not None else cfg.embodiment)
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
