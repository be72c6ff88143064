"""The policy folder: a directory of plain files, no pickles.

``config.json`` (``model_type``, policy config, embodiment), ``model.safetensors`` (every weight
and buffer, the normalization statistics included) and, for MoPA, ``backbone_config.json`` (the
Qwen3-VL config) and ``tokenizer/`` (tokenizer files). Loading
(:func:`mopa_rl.models.factory.load_policy`) needs neither the network nor the original pretrained
directory; the config's ``architecture`` says which class to rebuild (checkpoints written before it
existed are MoPA's; those written before ``model_type`` existed load the same way). A training
checkpoint is a policy folder plus training files (:mod:`mopa_rl.checkpoints` has the run layout).

:func:`save_pretrained_folder` (``FlowPolicy.save_pretrained``, the Hugging Face hub mixin) writes
the same folder, atomically, and for MoPA also ``backbone/``: the backbone as a standard Qwen3-VL
folder (``Qwen3VLForConditionalGeneration`` config, safetensors weights, tokenizer) that
``transformers`` loads on its own. Its LM head is tied to the input embeddings (as in
Qwen3-VL-2B): the policy reads hidden states, never logits, so it has no head of its own.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from safetensors.torch import save_file
from transformers import Qwen3VLConfig, Qwen3VLForConditionalGeneration

from mopa_rl.embodiment import Embodiment
from mopa_rl.models.config import PolicyConfig, to_policy_config

if TYPE_CHECKING:
    from mopa_rl.models.flow_policy import FlowPolicy

__all__ = [
    "BACKBONE_CONFIG",
    "BACKBONE_DIR",
    "FORMAT_VERSION",
    "MODEL_TYPES",
    "POLICY_CONFIG",
    "TOKENIZER_DIR",
    "WEIGHTS",
    "read_policy_config",
    "save_backbone_folder",
    "save_policy",
    "save_pretrained_folder",
]

FORMAT_VERSION = 1
POLICY_CONFIG = "config.json"
WEIGHTS = "model.safetensors"
BACKBONE_CONFIG = "backbone_config.json"
TOKENIZER_DIR = "tokenizer"
BACKBONE_DIR = "backbone"  #: save_pretrained only: the backbone as a standard Qwen3-VL folder
#: ``config.json``'s ``model_type`` per ``architecture`` (the Hugging Face convention: what a hub
#: tool reads to know which library and class a folder belongs to).
MODEL_TYPES = {"mopa": "mopa", "state_mlp": "mopa_state_mlp"}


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
        "model_type": MODEL_TYPES[policy.cfg.architecture],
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

    A file without ``model_type`` (written before it existed) is read the same way.

    Raises:
        FileNotFoundError: ``path`` has no ``config.json``.
        ValueError: the file's format version is not :data:`FORMAT_VERSION`, or its
            ``model_type`` is not the one of its architecture (e.g. a transformers config).
    """
    meta_file = Path(path) / POLICY_CONFIG
    if not meta_file.is_file():
        raise FileNotFoundError(f"{path} is not a policy checkpoint (no {POLICY_CONFIG})")
    meta = json.loads(meta_file.read_text())
    if meta.get("format") != FORMAT_VERSION:
        raise ValueError(
            f"{meta_file}: format {meta.get('format')!r}, expected {FORMAT_VERSION} "
            f"(model_type {meta.get('model_type')!r}; a mopa-rl policy folder is needed)"
        )
    cfg = to_policy_config(meta["policy"])
    want = MODEL_TYPES[cfg.architecture]
    if meta.get("model_type", want) != want:
        raise ValueError(
            f"{meta_file}: model_type {meta['model_type']!r} but architecture "
            f"{cfg.architecture!r}, expected model_type {want!r}"
        )
    return cfg, Embodiment.from_dict(meta["embodiment"])


def save_backbone_folder(policy: FlowPolicy, path: str | Path) -> None:
    """Write a MoPA policy's backbone to ``path`` as a standard Qwen3-VL folder.

    ``Qwen3VLForConditionalGeneration.from_pretrained(path)`` and ``AutoModel.from_pretrained(path)``
    load it with transformers alone; ``AutoTokenizer.from_pretrained(path)`` gives the tokenizer.
    transformers' own writer saves it (``model.`` key prefix, the head tied to the embeddings).
    """
    backbone = policy.perception.backbone
    config = Qwen3VLConfig.from_dict(backbone.config.to_dict())
    config.architectures = ["Qwen3VLForConditionalGeneration"]
    config.tie_word_embeddings = True  # no head of its own: lm_head is embed_tokens
    with torch.device("meta"):  # the wrapper's own weights are never allocated
        wrapper = Qwen3VLForConditionalGeneration(config)
    wrapper.model = backbone  # the policy's module itself, no copy
    wrapper.tie_weights()
    wrapper.save_pretrained(path)
    policy.perception.prompt.tokenizer.save_pretrained(path)


def save_pretrained_folder(policy: FlowPolicy, path: str | Path) -> None:
    """The policy folder (:func:`save_policy`) plus, for MoPA, ``backbone/``, into ``path``.

    Everything is written into a temporary sibling folder first and then moved into ``path``
    entry by entry (``os.replace``), so an interrupted save leaves no half-written file there.
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        save_policy(policy, tmp)
        if policy.cfg.architecture == "mopa":
            save_backbone_folder(policy, tmp / BACKBONE_DIR)
        for entry in sorted(tmp.iterdir()):
            dest = path / entry.name
            if dest.is_dir() and not dest.is_symlink():
                shutil.rmtree(dest)  # os.replace cannot replace a non-empty folder
            os.replace(entry, dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
