"""scripts/train.py end to end: checkpoints, exact resume after SIGKILL, typos, NaN stop."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from mopa_rl.train.checkpoint import latest_checkpoint, load_trainer_state

from .conftest import run_train, train_cmd

pytestmark = pytest.mark.slow


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return load_file(run / "checkpoints" / "last" / "model.safetensors")


def test_train_writes_checkpoints_and_logs(demo_dir: Path, cache_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = run_train(
        demo_dir, cache_dir, out, "train.steps=6", "train.checkpoint_every=3", "train.log_every=2"
    )
    assert "[train] 6 steps" in proc.stdout
    last = latest_checkpoint(out)
    assert last is not None and last.name == "step_00000006"
    for name in (
        "model.safetensors",
        "config.json",
        "backbone_config.json",
        "trainer_state.pt",
        "meta.json",
    ):
        assert (last / name).is_file(), name
    state = load_trainer_state(last)  # weights_only: plain tensors and values
    assert state["step"] == 6 and {"optimizer", "scheduler", "ranks", "world_size"} <= set(state)
    assert state["world_size"] == 1 and {
        "buffer",
        "rng",
        "loss_generator",
        "augment_generator",
    } <= set(state["ranks"][0])
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "last",
        "step_00000003",
        "step_00000006",
    ]
    csvs = list((out / "logs").rglob("train/loss.csv")) or list((out / "logs").rglob("*.csv"))
    assert csvs, "the CSV logger wrote nothing"
    # A second run into the same directory must not silently overwrite it.
    again = run_train(demo_dir, cache_dir, out, "train.steps=6", check=False)
    assert again.returncode != 0 and "resume=true" in again.stderr


def test_sigkill_then_resume_ends_with_the_uninterrupted_weights(
    demo_dir: Path, cache_dir: Path, tmp_path: Path
) -> None:
    # With image augmentation on: its shift generator must resume exactly too.
    common = (
        "train.steps=24",
        "train.checkpoint_every=6",
        "optim.ema_decay=0.9",
        "train.image_shift=4",
    )
    straight = tmp_path / "straight"
    run_train(demo_dir, cache_dir, straight, *common)

    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        train_cmd(demo_dir, cache_dir, killed, *common),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ},
    )
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        last = killed / "checkpoints" / "last"
        if last.is_symlink() and os.readlink(last) in ("step_00000012", "step_00000018"):
            break
        time.sleep(0.05)
    assert proc.poll() is None, (
        "the run ended before it could be killed:\n" + proc.stderr.read().decode()[-3000:]
    )
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert latest_checkpoint(killed).name in ("step_00000012", "step_00000018")

    run_train(demo_dir, cache_dir, killed, *common, "resume=true")
    a, b = _weights(straight), _weights(killed)
    assert a.keys() == b.keys()
    diff = [k for k in a if not torch.equal(a[k], b[k])]
    assert not diff, f"resumed weights differ in {diff[:5]}"
    ema_a = load_file(straight / "checkpoints" / "last" / "ema.safetensors")
    ema_b = load_file(killed / "checkpoints" / "last" / "ema.safetensors")
    assert all(torch.equal(ema_a[k], ema_b[k]) for k in ema_a)


def test_config_typo_is_rejected_at_start_up(
    demo_dir: Path, cache_dir: Path, tmp_path: Path
) -> None:
    proc = run_train(demo_dir, cache_dir, tmp_path / "typo", "train.stepz=5", check=False)
    assert proc.returncode != 0
    assert "stepz" in proc.stderr
    assert not (tmp_path / "typo" / "checkpoints").exists()


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(
    demo_dir: Path, cache_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "nan"
    run_train(demo_dir, cache_dir, out, "train.steps=2", "train.checkpoint_every=2")
    # Resume with an absurd learning rate (no clipping): the weights blow up within a few steps.
    proc = run_train(
        demo_dir, cache_dir, out, "resume=true",
        "train.steps=200", "train.checkpoint_every=50", "optim.lr=1e30", "optim.grad_clip=0",
        "optim.warmup_steps=0", check=False,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "NonFiniteLossError" in proc.stderr and "is not finite" in proc.stderr
    assert "Last good checkpoint" in proc.stderr
    last = latest_checkpoint(out)
    assert last is not None and last.name == "step_00000002"
    weights = load_file(last / "model.safetensors")
    assert all(torch.isfinite(v).all() for v in weights.values() if v.is_floating_point())
