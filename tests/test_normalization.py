"""Normalization stats and the normalizer the policy owns."""

from __future__ import annotations

import pytest
import torch

from mopa_rl.normalization import Normalizer, NormStats


def _stats() -> NormStats:
    return NormStats(
        mean=torch.tensor([1.0, -2.0, 0.0]),
        std=torch.tensor([2.0, 0.5, 0.0]),
        q01=torch.tensor([-3.0, -3.0, 4.0]),
        q99=torch.tensor([5.0, -1.0, 4.0]),
        count=10,
    )


def test_meanstd_and_quantile_formulas() -> None:
    x = torch.tensor([[3.0, -1.0, 7.0]])
    ms = Normalizer(_stats(), "meanstd")
    # zero std passes through shifted, never divides by zero
    torch.testing.assert_close(ms(x), torch.tensor([[1.0, 2.0, 7.0]]))
    q = Normalizer(_stats(), "quantile")
    # q01 -> -1, q99 -> +1; a constant dimension is only shifted
    torch.testing.assert_close(
        q(torch.tensor([[-3.0, -3.0, 4.0]])), torch.tensor([[-1.0, -1.0, 0.0]])
    )
    torch.testing.assert_close(q(torch.tensor([[5.0, -1.0, 5.0]])), torch.tensor([[1.0, 1.0, 1.0]]))
    for norm in (ms, q, Normalizer(_stats(), "identity")):
        torch.testing.assert_close(norm.unnormalize(norm(x)), x)


def test_state_dict_carries_the_parameters() -> None:
    a, b = Normalizer(_stats(), "quantile"), Normalizer(NormStats.identity(3), "quantile")
    b.load_state_dict(a.state_dict())
    x = torch.randn(5, 3)
    torch.testing.assert_close(a(x), b(x))


def test_json_round_trip_is_atomic(tmp_path) -> None:
    path = tmp_path / "stats.json"
    NormStats.save_json({"state": _stats(), "action": NormStats.identity(2)}, path)
    assert not (tmp_path / "stats.json.tmp").exists()
    back = NormStats.load_json(path)
    torch.testing.assert_close(back["state"].q99, _stats().q99)
    assert back["state"].count == 10 and back["action"].dim == 2


def test_bad_stats_are_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="non-finite"):
        NormStats(torch.tensor([float("nan")]), torch.ones(1), torch.zeros(1), torch.ones(1))
    with pytest.raises(ValueError, match="1-D of one size"):
        NormStats(torch.zeros(2), torch.ones(3), torch.zeros(2), torch.ones(2))
    with pytest.raises(KeyError, match="lack"):
        NormStats.from_dict({"mean": [0.0]}, source="x.json")
    with pytest.raises(ValueError, match="normalization mode"):
        Normalizer(_stats(), "minmax")
