"""The state-only baseline: reads the state alone, trains with the coupled loss, round-trips."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from mopa_rl.models import (
    FlowPolicy,
    MLPConfig,
    MoPAPolicy,
    PolicyConfig,
    StateMLPPolicy,
    load_policy,
    make_chunk_executor,
    make_policy,
)
from mopa_rl.normalization import NormStats
from mopa_rl.objectives import CoupledFlowMatchingLoss


def _config(**kw) -> PolicyConfig:
    return PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=64, depth=2), **kw)


def _stats() -> dict[str, NormStats]:
    g = torch.Generator().manual_seed(3)
    return {
        "state": NormStats(torch.randn(42, generator=g), torch.rand(42, generator=g) + 0.5,
                           -torch.ones(42), torch.ones(42)),
        "action": NormStats(torch.randn(11, generator=g) * 0.1, torch.rand(11, generator=g) + 0.2,
                            -torch.ones(11), torch.ones(11)),
    }  # fmt: skip


def test_reads_the_state_only(batch_factory) -> None:
    torch.manual_seed(0)
    policy = make_policy(_config(), norm_stats=_stats()).eval()
    assert isinstance(policy, StateMLPPolicy) and isinstance(policy, FlowPolicy)
    assert policy.in_keys == [("observation", "state")] and policy.cameras == ()
    td = batch_factory(3, chunk=False)
    other = td.clone()
    other["observation", "image", "fetch_head"] = torch.randint_like(
        other["observation", "image", "fetch_head"], 0, 256
    )
    bare = td.select(("observation", "state"))  # no images, no instruction at all
    with torch.no_grad():
        chunks = [
            policy.sample_chunk(x, torch.Generator().manual_seed(5)) for x in (td, other, bare)
        ]
        moved = td.clone()
        moved["observation", "state"] += 0.5
        shifted = policy.sample_chunk(moved, torch.Generator().manual_seed(5))
    assert chunks[0].shape == (3, 4, 11)
    assert torch.equal(chunks[0], chunks[1]) and torch.equal(chunks[0], chunks[2])
    assert not torch.allclose(chunks[0], shifted)  # the state does matter


def test_velocity_depends_on_the_noisy_chunk_and_time() -> None:
    torch.manual_seed(0)
    policy = make_policy(_config())
    from tensordict import TensorDict

    cond = policy.encode(TensorDict({("observation", "state"): torch.randn(2, 42)}, [2]))
    a_man, a_mob = torch.randn(2, 4, 8), torch.randn(2, 4, 3)
    tau = torch.tensor([0.2, 0.7])
    u = policy.velocity(cond, a_man, a_mob, tau)
    assert u[0].shape == (2, 4, 8) and u[1].shape == (2, 4, 3)
    assert not torch.allclose(policy.velocity(cond, a_man + 1, a_mob, tau)[1], u[1])  # coupled
    assert not torch.allclose(policy.velocity(cond, a_man, a_mob, tau + 0.1)[0], u[0])


def test_trains_with_the_coupled_loss(batch_factory) -> None:
    torch.manual_seed(0)
    policy = make_policy(_config())
    loss = CoupledFlowMatchingLoss(policy, generator=torch.Generator().manual_seed(0))
    batch = batch_factory(16)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    losses = []
    for _ in range(200):
        out = loss(batch)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(float(out["loss"].detach()))
    # Fresh noise and tau every step, but the target chunk is a function of the state: the
    # field can learn it, so the loss falls well below its start on this fixed batch.
    assert sum(losses[-20:]) < 0.6 * sum(losses[:20])


def test_round_trip_and_executor(tmp_path: Path, batch_factory) -> None:
    torch.manual_seed(0)
    policy = make_policy(_config(), norm_stats=_stats())
    policy.save(tmp_path)
    files = {p.name for p in tmp_path.iterdir()}
    assert files == {"config.json", "model.safetensors"}  # no backbone, no tokenizer
    assert json.loads((tmp_path / "config.json").read_text())["policy"]["architecture"] == (
        "state_mlp"
    )
    loaded = load_policy(tmp_path)
    assert isinstance(loaded, StateMLPPolicy) and loaded.cfg == policy.cfg
    td = batch_factory(2, chunk=False)
    with torch.no_grad():
        a = policy.sample_chunk(td, torch.Generator().manual_seed(1))
        b = loaded.sample_chunk(td, torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    assert make_chunk_executor(loaded, 2) is not None
    with pytest.raises(TypeError, match="StateMLPPolicy"):
        load_policy(tmp_path, expected=MoPAPolicy)  # a baseline checkpoint is not a MoPA


def test_config_checks() -> None:
    with pytest.raises(ValueError, match="architecture must be one of"):
        PolicyConfig(architecture="cnn")
    with pytest.raises(ValueError, match=r"mlp\.time_dim must be even"):
        MLPConfig(time_dim=3)


def test_noise_scale_zero_is_a_deterministic_policy(batch_factory) -> None:
    torch.manual_seed(0)
    policy = make_policy(_config(), norm_stats=_stats()).eval()
    td = batch_factory(2, chunk=False)
    with torch.no_grad():
        a = policy.sample_chunk(td, torch.Generator().manual_seed(1))
        b = policy.sample_chunk(td, torch.Generator().manual_seed(2))
        policy.noise_scale = 0.0
        c = policy.sample_chunk(td, torch.Generator().manual_seed(1))
        d = policy.sample_chunk(td, torch.Generator().manual_seed(2))
    assert not torch.allclose(a, b) and torch.equal(c, d)
