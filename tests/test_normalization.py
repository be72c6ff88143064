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
    x = torch.randn(5, 3, generator=torch.Generator().manual_seed(0))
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


def test_min_scale_floors_barely_moving_dimensions() -> None:
    # A dimension the demos barely move (std 1e-3, like Fetch's wrist roll under top-down
    # grasps) keeps a label 0.1 off its mean at 0.1 / floor, not at 100 standard deviations.
    stats = NormStats(
        mean=torch.tensor([0.0, 0.0, 0.0]),
        std=torch.tensor([0.5, 1e-3, 0.0]),
        q01=torch.tensor([-1.0, -1e-3, 0.0]),
        q99=torch.tensor([1.0, 1e-3, 0.0]),
    )
    x = torch.tensor([[0.5, 0.1, 0.1]])
    torch.testing.assert_close(Normalizer(stats, "meanstd")(x), torch.tensor([[1.0, 100.0, 0.1]]))
    for mode in ("meanstd", "quantile"):
        floored = Normalizer(stats, mode, min_scale=0.05)
        # the well-spread dimension is untouched, the barely moving one is divided by the floor,
        # the constant one still passes through
        torch.testing.assert_close(floored(x), torch.tensor([[0.5 / floored.scale[0], 2.0, 0.1]]))
        torch.testing.assert_close(floored.unnormalize(floored(x)), x)
    assert Normalizer(stats, "identity", min_scale=0.05)(x).equal(x)
    with pytest.raises(ValueError, match=r"min_scale must be >= 0, got -1\.0"):
        Normalizer(stats, "meanstd", min_scale=-1.0)


def test_the_policy_floors_its_normalizers_as_configured() -> None:
    from mopa_rl.models.config import PolicyConfig

    cfg = PolicyConfig()
    assert (cfg.state_norm_min_scale, cfg.action_norm_min_scale) == (0.01, 0.05)
    with pytest.raises(ValueError, match=r"action_norm_min_scale must be >= 0, got -0\.1"):
        PolicyConfig(action_norm_min_scale=-0.1)
