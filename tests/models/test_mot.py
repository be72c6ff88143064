"""Structured MoT decoder: visibility by perturbation, query updates, gradients, flow time."""

from __future__ import annotations

import itertools

import pytest
import torch

from mopa_rl.models.mot import STREAMS, MoTDecoder, stream_visibility

W, B = 32, 2
LENGTHS = (3, 3, 5, 5)  # Q^Manip, Q^Mob, X^man (1 + H), X^mob


def _decoder(variant: str = "mopa", depth: int = 1, skip_final: bool = False) -> MoTDecoder:
    torch.manual_seed(0)
    dec = MoTDecoder(W, depth, 4, 2.0, variant, skip_final_query_update=skip_final).eval()
    # Trained-like modulation: zero-initialized adaLN would hide the flow time at init.
    with torch.no_grad():
        for name, p in dec.named_parameters():
            if ".proj." in name:
                p.normal_(0, 0.05)
    return dec


def _streams(seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(B, n, W, generator=g) for n in LENGTHS]


def _run(dec: MoTDecoder, xs: list[torch.Tensor], tau=None, pad=None) -> tuple:
    tau = torch.full((B,), 0.3) if tau is None else tau
    with torch.no_grad():
        return dec(*xs, tau, pad)


@pytest.mark.parametrize("variant", ["mopa", "no_corresponding_access"])
def test_one_block_visibility_by_perturbation(variant: str) -> None:
    dec = _decoder(variant)
    base = _run(dec, _streams())
    visible = stream_visibility(variant)
    for col in range(4):
        xs = _streams()
        xs[col] = xs[col] + torch.randn_like(xs[col])
        out = _run(dec, xs)
        for row in range(4):
            pair = f"{STREAMS[col]} -> {STREAMS[row]}"
            if row == col or visible[row, col]:
                assert not torch.allclose(out[row], base[row]), f"allowed path {pair} had no effect"
            else:
                assert torch.equal(out[row], base[row]), f"blocked path {pair} leaked"


def test_paper_visibility_table() -> None:
    vis = stream_visibility("mopa")
    blocked = {("q_manip", "q_mob"), ("q_manip", "x_mob"), ("q_mob", "x_man")}
    for (i, a), (j, b) in itertools.product(enumerate(STREAMS), repeat=2):
        assert bool(vis[i, j]) == ((a, b) not in blocked and (b, a) not in blocked)
    assert stream_visibility("no_corresponding_access")[2:, :2].all()  # actions read both banks


def test_cross_branch_influence_is_indirect_through_the_action_streams() -> None:
    dec = _decoder(depth=2)
    base = _run(dec, _streams())
    xs = _streams()
    xs[1] = xs[1] + 1.0  # Q^Mob
    out = _run(dec, xs)
    assert not torch.allclose(out[2], base[2])  # X^man sees it via X^mob after two blocks
    # Q^Mob -> X^mob -> X^man -> Q^Manip takes three blocks: after two, Q^Manip is untouched
    assert torch.equal(out[0], base[0])


def test_no_joint_attention_keeps_query_states_fixed() -> None:
    dec = _decoder("no_joint_attention", depth=2)
    xs = _streams()
    out = _run(dec, xs)
    assert torch.equal(out[0], xs[0]) and torch.equal(out[1], xs[1])
    moved = _streams()
    moved[0] = moved[0] + 1.0
    assert not torch.allclose(_run(dec, moved)[2], out[2])  # actions still read the bank
    assert all(not blk.streams[i].update for blk in dec.blocks for i in (0, 1))
    assert not hasattr(dec.blocks[0].streams[0], "mlp")  # no dead weights


def test_final_block_skips_query_update_by_default() -> None:
    dec = _decoder(depth=2, skip_final=True)
    assert [blk.streams[0].update for blk in dec.blocks] == [True, False]
    assert [blk.streams[2].update for blk in dec.blocks] == [True, True]


def test_padded_query_tokens_have_no_influence() -> None:
    dec = _decoder()
    pad = torch.zeros(B, 3, dtype=torch.bool)
    pad[:, -1] = True
    xs = _streams()
    base = _run(dec, xs, pad=pad)
    xs[0][:, -1] += 5.0
    xs[1][:, -1] += 5.0
    out = _run(dec, xs, pad=pad)
    for i in (2, 3):
        assert torch.equal(out[i], base[i])
    assert torch.equal(out[0][:, :-1], base[0][:, :-1])


def test_flow_time_enters_every_block() -> None:
    dec = _decoder(depth=2)
    xs = _streams()
    a = _run(dec, xs, tau=torch.full((B,), 0.1))
    b = _run(dec, xs, tau=torch.full((B,), 0.9))
    assert all(not torch.allclose(x, y) for x, y in zip(a[2:], b[2:], strict=True))
    fresh = MoTDecoder(W, 1, 4, 2.0, skip_final_query_update=False)  # adaLN zero-init
    with torch.no_grad():
        c, d = fresh(*xs, torch.full((B,), 0.1)), fresh(*xs, torch.full((B,), 0.9))
    assert all(torch.equal(x, y) for x, y in zip(c, d, strict=True))


def test_gradients_reach_every_streams_weights() -> None:
    dec = _decoder(depth=2).train()
    xs = [x.requires_grad_() for x in _streams()]
    out = dec(*xs, torch.rand(B))
    sum(o.pow(2).sum() for o in out).backward()
    missing = [n for n, p in dec.named_parameters() if p.grad is None or not p.grad.abs().sum()]
    assert missing == []
    per_stream = {s: 0 for s in range(4)}
    for name, _ in dec.named_parameters():
        if ".streams." in name:
            per_stream[int(name.split(".streams.")[1].split(".")[0])] += 1
    assert len(set(per_stream.values())) == 1  # four complete, separate weight sets
    assert all(x.grad is not None for x in xs)


def test_each_block_is_one_module_with_all_four_streams() -> None:
    dec = _decoder(depth=3)
    for blk in dec.blocks:
        assert len(blk.streams) == 4
        names = {n.split(".")[1] for n, _ in blk.named_parameters()}
        assert names == {"0", "1", "2", "3"}
