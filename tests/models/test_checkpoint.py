"""Save/load: safetensors weights + json config + tokenizer files; exact round trip. Hugging
Face-style folders (``save_pretrained`` / ``from_pretrained``), the backbone as a Qwen3-VL folder
that transformers loads alone, and folders written before ``model_type`` existed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from transformers import AutoModel, AutoTokenizer, Qwen3VLForConditionalGeneration

from mopa_rl.models import (
    FlowPolicy,
    MLPConfig,
    MoPAPolicy,
    PolicyConfig,
    StateMLPPolicy,
    load_policy,
    make_policy,
)
from mopa_rl.models.checkpoint import save_policy
from mopa_rl.normalization import NormStats


def _stats() -> dict[str, NormStats]:
    return {
        "state": NormStats(torch.randn(42), torch.rand(42) + 0.5, -torch.ones(42), torch.ones(42)),
        "action": NormStats(torch.randn(11), torch.rand(11) + 0.5, -torch.ones(11), torch.ones(11)),
    }


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def _same_chunks(a: FlowPolicy, b: FlowPolicy, td) -> bool:
    with torch.no_grad():
        x = a.sample_chunk(td, torch.Generator().manual_seed(1))
        y = b.sample_chunk(td, torch.Generator().manual_seed(1))
    return torch.equal(x, y)


def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize("variant", ["mopa", "shared_query"])
def test_round_trip(tmp_path: Path, config_factory, batch_factory, variant: str) -> None:
    torch.manual_seed(0)
    stats = _stats()
    policy = make_policy(config_factory(variant=variant), norm_stats=stats)
    policy.save(tmp_path)
    files = _files(tmp_path)
    assert {
        "config.json",
        "backbone_config.json",
        "model.safetensors",
        "tokenizer/tokenizer.json",
    } <= files
    assert not any(f.endswith((".bin", ".pt", ".pth", ".pkl", ".ckpt")) for f in files)
    loaded = load_policy(tmp_path, expected=MoPAPolicy)
    assert loaded.cfg == policy.cfg and loaded.embodiment == policy.embodiment
    assert _same_weights(policy, loaded)
    assert torch.equal(loaded.action_normalizer.scale, stats["action"].std)
    assert _same_chunks(policy, loaded, batch_factory(2, chunk=False))


def test_load_rejects_a_non_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="not a policy checkpoint"):
        load_policy(tmp_path)


def test_save_pretrained_round_trip_and_a_transformers_backbone(
    tmp_path: Path, config_factory, batch_factory
) -> None:
    torch.manual_seed(0)
    policy = make_policy(config_factory(), norm_stats=_stats())
    out = tmp_path / "export"
    policy.save_pretrained(out)
    files = _files(out)
    assert {"config.json", "model.safetensors", "README.md", "backbone/config.json"} <= files
    assert {"backbone/model.safetensors", "backbone/tokenizer.json"} <= files
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]  # no temporary folder left
    meta = json.loads((out / "config.json").read_text())
    assert meta["model_type"] == "mopa" and meta["policy"]["architecture"] == "mopa"
    assert "library_name: mopa-rl" in (out / "README.md").read_text()

    loaded = MoPAPolicy.from_pretrained(out)
    assert isinstance(loaded, MoPAPolicy) and not loaded.training
    assert _same_weights(policy, loaded)
    assert _same_chunks(policy, loaded, batch_factory(2, chunk=False))
    assert isinstance(FlowPolicy.from_pretrained(out), MoPAPolicy)

    # transformers alone: the backbone folder is a Qwen3-VL checkpoint with every weight present.
    backbone = policy.perception.backbone
    full, info = Qwen3VLForConditionalGeneration.from_pretrained(
        out / "backbone", output_loading_info=True
    )
    assert not info["missing_keys"] and not info["unexpected_keys"]
    assert _same_weights(backbone, full.model)
    assert full.lm_head.weight is full.model.language_model.embed_tokens.weight  # tied
    assert _same_weights(backbone, AutoModel.from_pretrained(out / "backbone"))
    tok = AutoTokenizer.from_pretrained(out / "backbone")
    mine = policy.perception.prompt.tokenizer
    text = "open the fridge door <|image_pad|>"
    assert tok.encode(text) == mine.encode(text)


def test_save_pretrained_replaces_an_older_export(tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg = PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=16, depth=1))
    first, second = make_policy(cfg, norm_stats=_stats()), make_policy(cfg, norm_stats=_stats())
    first.save_pretrained(tmp_path / "p")
    second.save_pretrained(tmp_path / "p")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p"]
    assert "backbone" not in _files(tmp_path / "p")  # no backbone to export
    meta = json.loads((tmp_path / "p" / "config.json").read_text())
    assert meta["model_type"] == "mopa_state_mlp"
    loaded = FlowPolicy.from_pretrained(tmp_path / "p", device="cpu")
    assert isinstance(loaded, StateMLPPolicy) and _same_weights(loaded, second)
    with pytest.raises(TypeError, match="StateMLPPolicy"):
        MoPAPolicy.from_pretrained(tmp_path / "p")
    with pytest.raises(TypeError, match="unexpected arguments"):
        FlowPolicy.from_pretrained(tmp_path / "p", map_location="cpu")


def test_a_folder_written_before_model_type_existed_loads(
    tmp_path: Path, config_factory, batch_factory
) -> None:
    torch.manual_seed(0)
    policy = make_policy(config_factory(), norm_stats=_stats())
    save_policy(policy, tmp_path)
    meta = json.loads((tmp_path / "config.json").read_text())
    del meta["model_type"]  # exactly what the writer produced before
    (tmp_path / "config.json").write_text(json.dumps(meta, indent=1))
    for loaded in (load_policy(tmp_path), MoPAPolicy.from_pretrained(tmp_path)):
        assert _same_weights(policy, loaded)
    assert _same_chunks(policy, loaded, batch_factory(2, chunk=False))


def test_a_wrong_model_type_names_the_file(tmp_path: Path) -> None:
    cfg = PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=16, depth=1))
    make_policy(cfg).save(tmp_path)
    meta = json.loads((tmp_path / "config.json").read_text())
    (tmp_path / "config.json").write_text(json.dumps({**meta, "model_type": "mopa"}))
    with pytest.raises(ValueError, match=r"config\.json: model_type 'mopa' but architecture"):
        load_policy(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "qwen3_vl"}))
    with pytest.raises(ValueError, match=r"config\.json: format None.*'qwen3_vl'"):
        load_policy(tmp_path)
