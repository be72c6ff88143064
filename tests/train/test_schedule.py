"""Warmup + cosine schedule."""

from __future__ import annotations

import math

import pytest
import torch

from mopa_rl.train.schedule import WarmupCosine, make_scheduler


def test_warmup_then_cosine_to_the_floor() -> None:
    f = WarmupCosine(warmup=10, total=110, min_ratio=0.1)
    assert f(0) == pytest.approx(0.1) and f(9) == pytest.approx(1.0)
    assert f(10) == pytest.approx(1.0)
    assert f(60) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.5)))
    assert f(110) == pytest.approx(0.1) and f(500) == pytest.approx(0.1)


def test_scheduler_drives_the_optimizer_and_round_trips() -> None:
    p = torch.nn.Parameter(torch.zeros(2))
    opt = torch.optim.AdamW([p], lr=1.0)
    sched = make_scheduler(opt, warmup=2, total=6, min_ratio=0.0)
    lrs = []
    for _ in range(6):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[:2] == [0.5, 1.0] and lrs[2] == pytest.approx(1.0) and lrs[-1] < lrs[3]
    other = make_scheduler(torch.optim.AdamW([p], lr=1.0), warmup=2, total=6)
    other.load_state_dict(sched.state_dict())
    assert other.last_epoch == sched.last_epoch


@pytest.mark.parametrize(
    "kw",
    [
        {"warmup": -1, "total": 5},
        {"warmup": 1, "total": 0},
        {"warmup": 1, "total": 5, "min_ratio": 2.0},
    ],
)
def test_bad_schedules_are_refused(kw: dict) -> None:
    with pytest.raises(ValueError, match="bad schedule"):
        WarmupCosine(**kw)
