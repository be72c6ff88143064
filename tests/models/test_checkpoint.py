"""Save/load: safetensors weights + json config + tokenizer files; exact round trip."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from mopa_rl.models import MoPAPolicy, load_policy, make_policy
from mopa_rl.normalization import NormStats


@pytest.mark.parametrize("variant", ["mopa", "shared_query"])
def test_round_trip(tmp_path: Path, config_factory, batch_factory, variant: str) -> None:
    torch.manual_seed(0)
    stats = {
        "state": NormStats(torch.randn(42), torch.rand(42) + 0.5, -torch.ones(42), torch.ones(42)),
        "action": NormStats(torch.randn(11), torch.rand(11) + 0.5, -torch.ones(11), torch.ones(11)),
    }
    policy = make_policy(config_factory(variant=variant), norm_stats=stats)
    policy.save(tmp_path)
    files = {p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()}
    assert {
        "config.json",
        "backbone_config.json",
        "model.safetensors",
        "tokenizer/tokenizer.json",
    } <= files
    assert not any(f.endswith((".bin", ".pt", ".pth", ".pkl", ".ckpt")) for f in files)
    loaded = load_policy(tmp_path, expected=MoPAPolicy)
    assert loaded.cfg == policy.cfg and loaded.embodiment == policy.embodiment
    sd, sd2 = policy.state_dict(), loaded.state_dict()
    assert sd.keys() == sd2.keys() and all(torch.equal(sd[k], sd2[k]) for k in sd)
    assert torch.equal(loaded.action_normalizer.scale, stats["action"].std)
    td = batch_factory(2, chunk=False)
    with torch.no_grad():
        a = policy.sample_chunk(td, torch.Generator().manual_seed(1))
        b = loaded.sample_chunk(td, torch.Generator().manual_seed(1))
    assert torch.equal(a, b)


def test_load_rejects_a_non_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="not a policy checkpoint"):
        load_policy(tmp_path)
