"""Every ablation builds, has the paper's structure, and trains a step; gradient coverage."""

from __future__ import annotations

import pytest
import torch

from mopa_rl.models import make_policy
from mopa_rl.objectives.flow_matching import CoupledFlowMatchingLoss

VARIANTS = [
    ("mopa", 8),
    ("direct_vlm", 8),
    ("shared_query", 8),
    ("no_joint_attention", 8),
    ("no_corresponding_access", 8),
    ("mopa", 4),
    ("mopa", 16),
]


@pytest.mark.parametrize(("variant", "q"), VARIANTS)
def test_variant_builds_and_trains_a_step(config_factory, batch_factory, variant, q) -> None:
    torch.manual_seed(0)
    policy = make_policy(config_factory(variant=variant, queries_per_bank=q))
    loss_fn = CoupledFlowMatchingLoss(policy, generator=torch.Generator().manual_seed(0))
    opt = torch.optim.AdamW(loss_fn.parameters(), lr=1e-3)
    td = batch_factory(2)
    before = {n: p.detach().clone() for n, p in policy.named_parameters()}
    out = loss_fn(td)
    assert torch.isfinite(out["loss"]) and out["loss"] > 0
    out["loss"].backward()
    opt.step()
    moved = [n for n, p in policy.named_parameters() if not torch.equal(p, before[n])]
    assert len(moved) > 0.9 * len(before)
    assert torch.isfinite(loss_fn(td)["loss"])
    cond = policy.encode(td)
    n_q = {"direct_vlm": cond["manip_query_states"].shape[1], "shared_query": 2 * q}.get(variant, q)
    assert cond["manip_query_states"].shape == (2, n_q, 64)
    assert cond["mobile_query_states"].shape == (2, n_q, 64)


def test_variant_structure(config_factory) -> None:
    def build(variant):
        torch.manual_seed(0)
        return make_policy(config_factory(variant=variant))

    assert build("mopa").perception.bank_names == ("manip_queries", "mobile_queries")
    shared = build("shared_query").perception
    assert shared.bank_names == ("shared_queries",) and shared.shared_queries.shape == (16, 64)
    assert build("direct_vlm").perception.bank_names == ()
    nja = build("no_joint_attention").action_head.decoder
    assert not any(b.streams[0].update or b.streams[1].update for b in nja.blocks)
    nca = build("no_corresponding_access").action_head.decoder.visibility
    assert nca[2:, :2].all() and not nca[0, 1] and not nca[1, 0]
    # both keep branch-specific projections and the joint action update
    for v in ("direct_vlm", "shared_query"):
        head = build(v).action_head
        assert set(head.phi.keys()) == {"man", "mob"}
        assert head.decoder.blocks[0].streams[0].update


def test_gradients_reach_every_parameter(policy, batch_factory) -> None:
    loss_fn = CoupledFlowMatchingLoss(policy, generator=torch.Generator().manual_seed(0))
    loss_fn(batch_factory(2))["loss"].backward()
    silent = {n for n, p in policy.named_parameters() if p.grad is None or not p.grad.abs().sum()}
    # The decoder's flow-time MLP feeds only the zero-initialized adaLN projections: its
    # gradient is exactly zero until those move (first step). Nothing else may be silent.
    assert silent == {n for n, _ in policy.named_parameters() if "decoder.time_embed" in n}
    for name in ("streams.0.", "streams.1.", "streams.2.", "streams.3."):
        assert any(name in n for n, _ in policy.named_parameters() if n not in silent)
    torch.optim.SGD(policy.parameters(), lr=0.1).step()
    policy.zero_grad()
    loss_fn(batch_factory(2))["loss"].backward()
    silent = [n for n, p in policy.named_parameters() if p.grad is None or not p.grad.abs().sum()]
    assert silent == []
