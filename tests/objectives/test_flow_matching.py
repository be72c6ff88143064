"""CoupledFlowMatchingLoss against independent computations; the paper's tau convention pinned."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from mopa_rl.embodiment import FETCH
from mopa_rl.normalization import Normalizer, NormStats
from mopa_rl.objectives.flow_matching import CoupledFlowMatchingLoss


def _draws(seed: int, batch: int, horizon: int = 4):
    """tau, A0^man, A0^mob in the loss's documented draw order."""
    g = torch.Generator().manual_seed(seed)
    tau = torch.rand(batch, generator=g)
    return (
        tau,
        torch.randn(batch, horizon, 8, generator=g),
        torch.randn(batch, horizon, 3, generator=g),
    )


def _reference(u_hat: torch.Tensor, target: torch.Tensor, pad: torch.Tensor) -> float:
    """sum over valid (b, h) of ||.||^2 / (d_k * number of valid steps), in plain Python."""
    total, steps = 0.0, 0
    for b in range(u_hat.shape[0]):
        for h in range(u_hat.shape[1]):
            if pad[b, h]:
                continue
            steps += 1
            total += sum(
                (float(x) - float(y)) ** 2 for x, y in zip(u_hat[b, h], target[b, h], strict=True)
            )
    return total / (u_hat.shape[-1] * max(steps, 1))


def test_loss_matches_an_independent_computation(policy, batch_factory) -> None:
    td = batch_factory(3)
    td.set(
        "action_is_pad", torch.tensor([[0, 0, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]], dtype=torch.bool)
    )
    loss_fn = CoupledFlowMatchingLoss(
        policy, lambda_man=2.0, lambda_mob=0.5, generator=torch.Generator().manual_seed(5)
    )
    with torch.no_grad():
        out = loss_fn(td)
        tau, a0_man, a0_mob = _draws(5, 3)
        a1 = td["vla_action", "chunk"]  # identity normalizer
        a1_man, a1_mob = a1[..., :8], a1[..., 8:]
        t = tau[:, None, None]
        u_man, u_mob = policy.velocity(
            policy.encode(td), (1 - t) * a0_man + t * a1_man, (1 - t) * a0_mob + t * a1_mob, tau
        )
    pad = td["action_is_pad"]
    want_man = 2.0 * _reference(u_man, a1_man - a0_man, pad)
    want_mob = 0.5 * _reference(u_mob, a1_mob - a0_mob, pad)
    assert out["loss_man"].item() == pytest.approx(want_man, rel=1e-5)
    assert out["loss_mob"].item() == pytest.approx(want_mob, rel=1e-5)
    assert out["loss"].item() == pytest.approx(want_man + want_mob, rel=1e-5)


class _RecordingPolicy(nn.Module):
    """Stands in for MoPAPolicy: records what the loss feeds the vector field."""

    def __init__(self, stats: NormStats | None = None) -> None:
        super().__init__()
        self.embodiment, self.chunk_size = FETCH, 4
        self.action_normalizer = Normalizer(stats or NormStats.identity(11))
        self.in_keys = []
        self.seen: dict[str, torch.Tensor] = {}

    @property
    def device(self) -> torch.device:
        return torch.device("cpu")

    def encode(self, td):
        return TensorDict({}, batch_size=td.batch_size)

    def velocity(self, cond, a_man, a_mob, tau):
        self.seen = {"a_man": a_man, "a_mob": a_mob, "tau": tau}
        return torch.zeros_like(a_man), torch.zeros_like(a_mob)


def _chunk_td(batch: int = 4, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {"vla_action": {"chunk": torch.randn(batch, 4, 11, generator=g) * 3 + 1}}, [batch]
    )


def test_paper_convention_tau_zero_noise_tau_one_data() -> None:
    stats = NormStats(
        torch.full((11,), 1.0), torch.full((11,), 3.0), -torch.ones(11), torch.ones(11)
    )
    stub = _RecordingPolicy(stats)
    td = _chunk_td()
    out = CoupledFlowMatchingLoss(stub, generator=torch.Generator().manual_seed(1))(td)
    tau, a0_man, a0_mob = _draws(1, 4)
    a1 = (td["vla_action", "chunk"] - 1.0) / 3.0  # the loss works in normalized action space
    t = tau[:, None, None]
    # one tau shared by both branches; A_tau = (1 - tau) A_0 + tau A_1
    torch.testing.assert_close(stub.seen["tau"], tau)
    torch.testing.assert_close(stub.seen["a_man"], (1 - t) * a0_man + t * a1[..., :8])
    torch.testing.assert_close(stub.seen["a_mob"], (1 - t) * a0_mob + t * a1[..., 8:])
    # zero prediction: the loss is the target U = A_1 - A_0, Frobenius-normalized by H d_k
    u_man = a1[..., :8] - a0_man
    want = (torch.linalg.matrix_norm(u_man) ** 2 / (4 * 8)).mean()
    torch.testing.assert_close(out["loss_man"], want)


def test_padded_steps_are_excluded() -> None:
    td = _chunk_td()
    pad = torch.zeros(4, 4, dtype=torch.bool)
    pad[:, 2:] = True
    td.set("action_is_pad", pad)
    loss_fn = CoupledFlowMatchingLoss(
        _RecordingPolicy(), generator=torch.Generator().manual_seed(2)
    )
    a = loss_fn(td)
    edited = td.clone()
    edited["vla_action", "chunk"][:, 2:] = 1e3
    loss_fn.generator = torch.Generator().manual_seed(2)
    b = loss_fn(edited)
    torch.testing.assert_close(a["loss"], b["loss"])
    loss_fn.generator = torch.Generator().manual_seed(2)
    unpadded = loss_fn(td.exclude("action_is_pad"))
    assert not torch.allclose(unpadded["loss"], a["loss"])


def test_beta_time_sampling() -> None:
    loss_fn = CoupledFlowMatchingLoss(
        _RecordingPolicy(), tau_sampling="beta", generator=torch.Generator().manual_seed(0)
    )
    tau = loss_fn.sample_tau(20000, torch.device("cpu"))
    assert tau.min() >= 0 and tau.max() <= 1
    assert tau.mean().item() == pytest.approx(1 - 1.5 / 2.5, abs=0.01)  # 1 - E[Beta(1.5, 1)]
    loss_fn.generator = torch.Generator().manual_seed(0)
    torch.testing.assert_close(loss_fn.sample_tau(20000, torch.device("cpu")), tau)  # reproducible
    uniform = CoupledFlowMatchingLoss(
        _RecordingPolicy(), generator=torch.Generator().manual_seed(0)
    )
    assert uniform.sample_tau(20000, torch.device("cpu")).mean().item() == pytest.approx(
        0.5, abs=0.01
    )
    with pytest.raises(ValueError, match="tau_sampling"):
        CoupledFlowMatchingLoss(_RecordingPolicy(), tau_sampling="logit")


def test_keys_are_configurable_and_checked() -> None:
    torch.manual_seed(0)
    loss_fn = CoupledFlowMatchingLoss(_RecordingPolicy())
    loss_fn.set_keys(action_chunk=("demo", "chunk"), action_is_pad="pad")
    td = TensorDict(
        {"demo": {"chunk": torch.randn(2, 4, 11)}, "pad": torch.zeros(2, 4, dtype=torch.bool)}, [2]
    )
    assert set(loss_fn(td).keys()) == {"loss_man", "loss_mob", "loss"}
    assert ("demo", "chunk") in loss_fn.in_keys
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss_fn.set_keys(chunk="x")
    bad = TensorDict({"demo": {"chunk": torch.randn(2, 3, 11)}}, [2])
    with pytest.raises(
        ValueError, match=r"\('demo', 'chunk'\): expected \(B, 4, 11\), got \(2, 3, 11\)"
    ):
        loss_fn(bad)
    with pytest.raises(ValueError, match=r"pad: expected \(B, H\)"):
        loss_fn(td.set("pad", torch.zeros(2, 3, dtype=torch.bool)))
