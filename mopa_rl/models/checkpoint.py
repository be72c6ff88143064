"""Policy checkpoints: a directory of plain files, no pickles.

``config.json`` (policy config + embodiment), ``model.safetensors`` (every weight and buffer, the
normalization statistics included) and, for MoPA, ``backbone_config.json`` (the Qwen3-VL config)
and ``tokenizer/`` (tokenizer files). Loading needs neither the network nor the original
pretrained directory; the config's ``architecture`` says which class to rebuild (checkpoints
written before it existed are MoPA's).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from safetensors.torch import load_file, save_file
from transformers import AutoTokenizer, Qwen3VLConfig

from mopa_rl.embodiment import Embodiment
from mopa_rl.models.backbone import build_backbone, configure_training
from mopa_rl.models.config import to_policy_config

if TYPE_CHECKING:
    from mopa_rl.models.flow_policy import FlowPolicy

__all__ = ["load_policy", "save_policy"]

FORMAT_VERSION = 1


def save_policy(
    policy: FlowPolicy, path: str | Path, state_dict: dict[str, torch.Tensor] | None = None
) -> None:
    """Write ``policy`` (a :class:`~mopa_rl.models.flow_policy.FlowPolicy`) into directory ``path``.

    ``state_dict`` replaces ``policy.state_dict()`` (e.g. the full weights gathered from an
    FSDP-sharded policy).
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": FORMAT_VERSION,
        "policy": policy.cfg.to_dict(),
        "embodiment": policy.embodiment.to_dict(),
    }
    (path / "config.json").write_text(json.dumps(meta, indent=1))
    if policy.cfg.architecture == "mopa":
        policy.perception.backbone.config.to_json_file(path / "backbone_config.json")
        policy.perception.prompt.tokenizer.save_pretrained(path / "tokenizer")
    weights = policy.state_dict() if state_dict is None else state_dict
    state = {k: v.detach().contiguous().cpu() for k, v in weights.items()}
    save_file(state, path / "model.safetensors", metadata={"format": str(FORMAT_VERSION)})


def load_policy(path: str | Path, device: torch.device | str | None = None) -> FlowPolicy:
    """Rebuild the policy saved in ``path`` and load its weights (strict)."""
    from mopa_rl.models.factory import assemble_policy
    from mopa_rl.models.state_mlp import StateMLPPolicy

    path = Path(path)
    meta_file = path / "config.json"
    if not meta_file.is_file():
        raise FileNotFoundError(f"{path} is not a policy checkpoint (no config.json)")
    meta = json.loads(meta_file.read_text())
    if meta.get("format") != FORMAT_VERSION:
        raise ValueError(f"{meta_file}: format {meta.get('format')!r}, expected {FORMAT_VERSION}")
    cfg = to_policy_config(meta["policy"])
    embodiment = Embodiment.from_dict(meta["embodiment"])
    if cfg.architecture == "state_mlp":
        policy: FlowPolicy = StateMLPPolicy(cfg, embodiment)
    else:
        tokenizer = AutoTokenizer.from_pretrained(path / "tokenizer")
        config = Qwen3VLConfig.from_json_file(path / "backbone_config.json")
        backbone = build_backbone(config, cfg.backbone)
        configure_training(backbone, cfg.backbone)
        policy = assemble_policy(cfg, backbone, tokenizer, embodiment)
    policy.load_state_dict(load_file(path / "model.safetensors"), strict=True)
    return policy.to(device) if device is not None else policy
