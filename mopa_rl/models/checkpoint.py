"""The policy folder: a directory of plain files, no pickles.

``config.json`` (policy config + embodiment), ``model.safetensors`` (every weight and buffer, the
normalization statistics included) and, for MoPA, ``backbone_config.json`` (the Qwen3-VL config)
and ``tokenizer/`` (tokenizer files). Loading (:func:`mopa_rl.models.factory.load_policy`) needs
neither the network nor the original pretrained directory; the config's ``architecture`` says which
class to rebuild (checkpoints written before it existed are MoPA's). A training checkpoint is a
policy folder plus training files (:mod:`mopa_rl.checkpoints` has the whole run layout).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from safetensors.torch import save_file

from mopa_rl.embodiment import Embodiment
from mopa_rl.models.config import PolicyConfig, to_policy_config

if TYPE_CHECKING:
    from mopa_rl.models.flow_policy import FlowPolicy

__all__ = [
    "BACKBONE_CONFIG",
    "FORMAT_VERSION",
    "POLICY_CONFIG",
    "TOKENIZER_DIR",
    "WEIGHTS",
    "read_policy_config",
    "save_policy",
]

FORMAT_VERSION = 1
POLICY_CONFIG = "config.json"
WEIGHTS = "model.safetensors"
BACKBONE_CONFIG = "backbone_config.json"
TOKENIZER_DIR = "tokenizer"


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
    (path / POLICY_CONFIG).write_text(json.dumps(meta, indent=1))
    if policy.cfg.architecture == "mopa":
        policy.perception.backbone.config.to_json_file(path / BACKBONE_CONFIG)
        policy.perception.prompt.tokenizer.save_pretrained(path / TOKENIZER_DIR)
    weights = policy.state_dict() if state_dict is None else state_dict
    state = {k: v.detach().contiguous().cpu() for k, v in weights.items()}
    save_file(state, path / WEIGHTS, metadata={"format": str(FORMAT_VERSION)})


def read_policy_config(path: str | Path) -> tuple[PolicyConfig, Embodiment]:
    """The policy config and embodiment a policy folder was saved with.

    Raises:
        FileNotFoundError: ``path`` has no ``config.json``.
        ValueError: the file's format version is not :data:`FORMAT_VERSION`.
    """
    meta_file = Path(path) / POLICY_CONFIG
    if not meta_file.is_file():
        raise FileNotFoundError(f"{path} is not a policy checkpoint (no {POLICY_CONFIG})")
    meta = json.loads(meta_file.read_text())
    if meta.get("format") != FORMAT_VERSION:
        raise ValueError(f"{meta_file}: format {meta.get('format')!r}, expected {FORMAT_VERSION}")
    return to_policy_config(meta["policy"]), Embodiment.from_dict(meta["embodiment"])
