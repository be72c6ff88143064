"""Query representation statistics against brute force; frame selection; variants without banks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mopa_rl.analysis.representations import (
    QueryStates,
    collect_query_states,
    mean_cosines,
    summarize_states,
)
from mopa_rl.analysis.sources import demo_batches, load_policy, open_demos, pick_rows

from .conftest import DEMO_FRAMES


def _brute_force(a: torch.Tensor, b: torch.Tensor) -> dict[str, float]:
    cos = torch.nn.functional.cosine_similarity(
        torch.cat([a, b]).double()[:, None], torch.cat([a, b]).double()[None], dim=-1
    )
    n = len(a)
    off = ~torch.eye(len(cos), dtype=torch.bool)
    return {
        "manip_manip": float(cos[:n, :n][off[:n, :n]].mean()),
        "mobile_mobile": float(cos[n:, n:][off[n:, n:]].mean()),
        "cross": float(cos[:n, n:].mean()),
    }


def test_mean_cosines_equal_brute_force() -> None:
    g = torch.Generator().manual_seed(0)
    a = torch.randn(37, 8, generator=g) + 1.0  # a shared direction: clearly positive within
    b = torch.randn(23, 8, generator=g) - 1.0
    got, want = mean_cosines(a, b), _brute_force(a, b)
    assert got.keys() == want.keys()
    for k in want:
        assert got[k] == pytest.approx(want[k], abs=1e-9), k
    assert got["manip_manip"] > 0.3 and got["cross"] < -0.3
    assert mean_cosines(a[:1], b)["manip_manip"] is None  # no pair of distinct states


def _states(n: int = 10, q: int = 4, d: int = 16) -> QueryStates:
    g = torch.Generator().manual_seed(1)
    return QueryStates(
        torch.randn(n, q, d, generator=g) + 2, torch.randn(n, q, d, generator=g), "mopa"
    )


def test_summary_ranges_and_shapes() -> None:
    s = summarize_states(_states(), heatmap_states=20, tsne_points=30, tsne_iter=250, seed=0)
    assert s.heatmap.shape == (20, 20) and s.heatmap_manip == 10
    assert np.all(np.abs(s.heatmap) <= 1.0) and np.allclose(np.diag(s.heatmap), 1.0, atol=1e-5)
    assert s.slot_cosine.shape == (8, 8) and np.allclose(np.diag(s.slot_cosine), 1.0, atol=1e-5)
    assert s.tsne.shape == (30, 2) and np.isfinite(s.tsne).all() and s.tsne_is_manip.sum() == 15
    assert 0.0 <= s.negative_cross_share <= 1.0
    assert all(-1.0 <= v <= 1.0 for v in s.mean_cosine.values())
    again = summarize_states(_states(), heatmap_states=20, tsne_points=30, tsne_iter=250, seed=0)
    assert np.array_equal(s.heatmap, again.heatmap) and np.allclose(s.tsne, again.tsne)
    with pytest.raises(ValueError, match="heatmap_states"):
        summarize_states(_states(), heatmap_states=1)


def test_pick_rows_is_a_seeded_fraction() -> None:
    rows = pick_rows(31, fraction=0.2, seed=3)
    assert len(rows) == math.ceil(0.2 * 31) and torch.equal(rows, rows.sort().values)
    assert len(set(rows.tolist())) == len(rows) and rows.max() < 31
    assert torch.equal(rows, pick_rows(31, fraction=0.2, seed=3))
    assert not torch.equal(rows, pick_rows(31, fraction=0.2, seed=4))
    assert len(pick_rows(31, fraction=1.0)) == 31 and len(pick_rows(31, count=4)) == 4
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match=f"fraction={bad}"):
            pick_rows(31, fraction=bad)


def test_states_of_a_checkpoint_on_demo_frames(tiny_run, demo_dir, cache_dir) -> None:
    policy, ckpt = load_policy(str(tiny_run))
    assert ckpt.name == "step_00000001" and not policy.training
    buffer = open_demos(str(demo_dir), policy.cameras, str(cache_dir))
    assert len(buffer) == DEMO_FRAMES
    rows = pick_rows(len(buffer), fraction=0.2, seed=0)
    batches = list(demo_batches(buffer, rows, batch_size=4))
    assert [len(info) for _, info in batches] == [4, 3]
    assert batches[0][1][0]["row"] == int(rows[0]) and "instruction" in batches[0][1][0]
    states = collect_query_states(policy, (td for td, _ in batches))
    assert states.manip.shape == states.mobile.shape == (7, 8, 64) and states.note is None
    assert torch.isfinite(states.manip).all()


def test_variants_without_two_banks(policy_factory, batch_factory) -> None:
    with pytest.raises(ValueError, match="direct_vlm"):
        collect_query_states(policy_factory("direct_vlm"), [batch_factory(2)])
    shared = collect_query_states(policy_factory("shared_query"), [batch_factory(2)])
    assert torch.equal(shared.manip, shared.mobile) and "shared_query" in shared.note


def test_load_policy_errors_name_the_checkpoint(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="checkpoint="):
        load_policy(str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match="checkpoint="):
        load_policy(str(tmp_path))  # exists, but holds no checkpoint
    with pytest.raises(ValueError, match="checkpoint"):
        load_policy(None)
