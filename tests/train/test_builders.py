"""Training builders: the logger (a resumed run keeps logging into its own folder), the
optimizer's parameter groups, gradient clipping, and the distributed wrapper's strategies."""

from __future__ import annotations

import contextlib
import csv
import math
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from torch import nn

from mopa_rl.models import PolicyConfig, make_policy
from mopa_rl.train.builders import make_logger, make_optimizer
from mopa_rl.train.config import OptimConfig
from mopa_rl.train.distributed import DistContext, unwrap, wrap_model
from mopa_rl.train.loop import _update


def _rows(path: Path) -> list[tuple[int, float]]:
    return [(int(r[0]), float(r[1])) for r in csv.reader(path.open()) if r]


def test_resumed_logger_follows_a_moved_run_folder(tmp_path: Path) -> None:
    cfg = SimpleNamespace(logger=SimpleNamespace(backend="csv", project="mopa-rl"))
    old, new = tmp_path / "old_run", tmp_path / "new_run"
    logger = make_logger(cfg, old, None)
    logger.log_scalar("train/loss", 1.0, step=1)
    state = logger.state_dict()
    shutil.move(old, new)  # the run is moved (or copied) before it is resumed

    resumed = make_logger(cfg, new, state)
    resumed.log_scalar("train/loss", 0.5, step=2)
    resumed.flush()
    assert not old.exists()
    # The moved folder's file is continued: its history, then the resumed run's rows.
    assert list((new / "logs").rglob("loss.csv")) == [
        new / "logs" / "old_run" / "scalars" / "train" / "loss.csv"
    ]
    assert _rows(new / "logs" / "old_run" / "scalars" / "train" / "loss.csv") == [
        (1, 1.0),
        (2, 0.5),
    ]


# -- optimizer groups and gradient clipping ------------------------------------------------------
class _Toy(nn.Module):
    """Parameter names as in the policy: ``perception.backbone.*`` is the backbone."""

    def __init__(self) -> None:
        super().__init__()
        self.perception = nn.Module()
        self.perception.backbone = nn.Sequential(nn.Linear(3, 4), nn.LayerNorm(4))
        self.perception.frozen = nn.Linear(2, 2)
        self.perception.frozen.requires_grad_(False)
        self.head = nn.Linear(4, 2)


def test_optimizer_decays_matrices_only_and_gives_the_backbone_its_own_lr() -> None:
    torch.manual_seed(0)
    toy = _Toy()
    opt = make_optimizer(toy, OptimConfig(lr=0.1, backbone_lr=0.5, weight_decay=0.2))
    names = {id(p): n for n, p in toy.named_parameters()}
    groups = {
        (g["lr"], g["weight_decay"]): sorted(names[id(p)] for p in g["params"])
        for g in opt.param_groups
    }
    assert groups == {
        (0.5, 0.2): ["perception.backbone.0.weight"],
        (0.5, 0.0): [
            "perception.backbone.0.bias",
            "perception.backbone.1.bias",
            "perception.backbone.1.weight",
        ],  # LayerNorm's weight is 1-D: not decayed
        (0.1, 0.2): ["head.weight"],
        (0.1, 0.0): ["head.bias"],
    }  # fmt: skip  (the frozen layer is in no group)
    # Behaviour: with zero gradients AdamW's step is the decoupled decay alone, p <- p (1 - lr wd).
    before = {n: p.detach().clone() for n, p in toy.named_parameters()}
    for p in toy.parameters():
        p.grad = torch.zeros_like(p)
    opt.step()
    factor = {"perception.backbone.0.weight": 1 - 0.5 * 0.2, "head.weight": 1 - 0.1 * 0.2}
    for n, p in toy.named_parameters():
        torch.testing.assert_close(p.detach(), before[n] * factor.get(n, 1.0), rtol=0, atol=1e-7)


def test_optimizer_without_backbone_lr_uses_lr_everywhere_and_refuses_a_frozen_model() -> None:
    torch.manual_seed(0)
    opt = make_optimizer(_Toy(), OptimConfig(lr=0.3))
    assert [g["lr"] for g in opt.param_groups] == [0.3] * 4
    assert sorted(g["weight_decay"] for g in opt.param_groups) == [0.0, 0.0, 0.01, 0.01]
    with pytest.raises(ValueError, match="no trainable parameters"):
        make_optimizer(_Toy().requires_grad_(False), OptimConfig())


def test_backbone_group_is_exactly_the_policys_backbone() -> None:
    torch.manual_seed(0)
    policy = make_policy(PolicyConfig(image_size=[64, 64]))
    opt = make_optimizer(policy, OptimConfig(lr=0.1, backbone_lr=0.01))
    in_bb = {id(p) for g in opt.param_groups if g["lr"] == 0.01 for p in g["params"]}
    trainable = [p for p in policy.perception.backbone.parameters() if p.requires_grad]
    assert trainable and in_bb == {id(p) for p in trainable}
    assert sum(len(g["params"]) for g in opt.param_groups) == sum(
        p.requires_grad for p in policy.parameters()
    )


def _fake_run(grad_clip: float | None) -> SimpleNamespace:
    """What ``_update`` touches of a TrainingRun: loss = 10 * w . (3, 4), so the gradient is
    (30, 40) with norm 50; plain SGD with lr 1 makes the step equal to the (clipped) gradient."""
    w = nn.Parameter(torch.zeros(2))
    optim = OptimConfig() if grad_clip is None else OptimConfig(grad_clip=grad_clip)

    def model(batch: torch.Tensor) -> tuple[torch.Tensor, ...]:
        loss = 10 * (w * batch).sum()
        return loss, loss, loss

    return SimpleNamespace(
        model=model,
        policy=SimpleNamespace(parameters=lambda: [w]),
        weight=w,
        optimizer=torch.optim.SGD([w], lr=1.0),
        scheduler=SimpleNamespace(step=lambda: None),
        ema=None,
        step=0,
        cfg=SimpleNamespace(optim=optim),
    )


def test_update_clips_the_global_gradient_norm_to_one_by_default() -> None:
    run = _fake_run(None)  # OptimConfig's default grad_clip
    _, norm = _update(run, torch.tensor([3.0, 4.0]), contextlib.nullcontext)
    assert float(norm) == pytest.approx(50.0)  # the norm before clipping is logged
    torch.testing.assert_close(run.weight.detach(), torch.tensor([-0.6, -0.8]))  # norm 1
    assert run.step == 1
    off = _fake_run(0.0)  # grad_clip=0: no clipping, the logged norm is NaN
    _, norm = _update(off, torch.tensor([3.0, 4.0]), contextlib.nullcontext)
    assert math.isnan(float(norm))
    torch.testing.assert_close(off.weight.detach(), torch.tensor([-30.0, -40.0]))


def test_wrap_model_refuses_an_unknown_strategy_and_is_identity_for_one_process() -> None:
    model = nn.Linear(2, 2)
    with pytest.raises(ValueError, match="must be 'ddp' or 'fsdp', got 'zero3'"):
        wrap_model(model, DistContext(), "zero3")
    assert wrap_model(model, DistContext(), "ddp") is model
    assert wrap_model(model, DistContext(), "fsdp") is model
    assert unwrap(model) is model


@pytest.mark.parametrize("warmup", [True, False])
def test_ema_follows_the_warmup_formula(warmup: bool) -> None:
    """Weights w_0 (the copy), w_1, ...: the EMA after each update against the recurrence written
    out here, e_n = d_n e_{n-1} + (1 - d_n) w_n with d_n = min(0.99, (1 + n) / (10 + n))."""
    from mopa_rl.train.builders import make_ema

    model = nn.Linear(1, 1, bias=False)
    ema = make_ema(model, 0.99, warmup=warmup)
    expected = None
    for n, w in enumerate([3.0, -1.0, 2.0, 5.0, 0.5] + [1.0] * 300):
        with torch.no_grad():
            model.weight.fill_(w)
        ema.update_parameters(model)
        if n == 0:
            expected = w
        else:
            d = min(0.99, (1 + n) / (10 + n)) if warmup else 0.99
            expected = d * expected + (1 - d) * w
        assert ema.module.weight.item() == pytest.approx(expected, rel=1e-5, abs=1e-6)
    # With the ramp the first weights are forgotten; with a constant 0.99 they still weigh ~5%.
    assert abs(ema.module.weight.item() - 1.0) < (1e-3 if warmup else 0.2)


def test_adamw_kernels_agree_and_auto_fuses_plain_parameters() -> None:
    def trained(implementation: str) -> list[torch.Tensor]:
        torch.manual_seed(0)
        toy = _Toy()
        opt = make_optimizer(toy, OptimConfig(lr=0.05, implementation=implementation))
        g = torch.Generator().manual_seed(1)
        for _ in range(5):
            for p in toy.parameters():
                p.grad = torch.randn(p.shape, generator=g)
            opt.step()
        return [p.detach().clone() for p in toy.parameters()]

    loop, foreach, fused = trained("for_loop"), trained("foreach"), trained("fused")
    assert all(torch.equal(a, b) for a, b in zip(loop, foreach, strict=True))  # same operations
    for a, b in zip(loop, fused, strict=True):  # one kernel: the same update to float rounding
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
    assert all(g["fused"] for g in make_optimizer(_Toy(), OptimConfig()).param_groups)
    with pytest.raises(ValueError, match=r"optim\.implementation must be one of"):
        make_optimizer(_Toy(), OptimConfig(implementation="apex"))
