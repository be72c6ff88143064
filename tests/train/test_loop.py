"""scripts/train.py end to end: checkpoints, exact resume after SIGKILL, typos, NaN stop."""

from __future__ import annotations

import csv
import math
import os
import re
import signal
import subprocess
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from mopa_rl.checkpoints import latest_checkpoint
from mopa_rl.train.checkpoint import load_trainer_state

from .conftest import run_train, train_cmd

pytestmark = pytest.mark.slow


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return load_file(run / "checkpoints" / "last" / "model.safetensors")


def _csv(run: Path, name: str) -> list[tuple[int, float]]:
    path = run / "logs" / run.name / "scalars" / "train" / f"{name}.csv"
    return [(int(r[0]), float(r[1])) for r in csv.reader(path.open()) if r]


def test_train_writes_checkpoints_and_logs(demo_dir: Path, cache_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = run_train(
        demo_dir, cache_dir, out, "train.steps=6", "train.checkpoint_every=2", "train.log_every=2"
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
    # Saved at steps 2, 4 and 6; train.keep_last=2 (the default) keeps the newest two.
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "last",
        "step_00000004",
        "step_00000006",
    ]
    # The logs hold the values, every log_every steps.
    loss = _csv(out, "loss")
    assert [s for s, _ in loss] == [2, 4, 6] and all(math.isfinite(v) and v > 0 for _, v in loss)
    final = float(re.search(r"final loss (\S+),", proc.stdout).group(1))
    assert loss[-1][1] == pytest.approx(final, abs=5e-5)  # the run's own final loss
    # quickstart: lr 1e-3, 200 warmup steps: (s + 1) / 200 of the peak after step s
    lr = _csv(out, "lr")
    assert lr == [(s, pytest.approx(1e-3 * (s + 1) / 200)) for s in (2, 4, 6)]
    # clipping is on by default (optim.grad_clip=1.0), so the norm is measured, not NaN
    assert all(math.isfinite(v) and v > 0 for _, v in _csv(out, "grad_norm"))
    # A save killed half-way leaves a hidden folder and link; the next start removes them. A
    # second run into the same directory must not silently overwrite it.
    (out / "checkpoints" / ".tmp-step_00000008-99").mkdir()
    os.symlink("step_00000008", out / "checkpoints" / ".last-99")
    again = run_train(demo_dir, cache_dir, out, "train.steps=6", check=False)
    assert again.returncode != 0 and "resume=true" in again.stderr
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "last",
        "step_00000004",
        "step_00000006",
    ]


# The child: scripts/train.py, stopped right after optimizer step STOP (between two checkpoints)
# until the parent kills it; it says so on stdout, so the kill never depends on timing.
_STOPPED_CHILD = """
import runpy, sys, time
import mopa_rl.train.loop as loop

stop, update = int(sys.argv[1]), loop._update

def stopping_update(run, batch, autocast):
    out = update(run, batch, autocast)
    if run.step == stop:
        print(f"STOPPED {run.step}", flush=True)
        time.sleep(600)
    return out

loop._update = stopping_update
sys.argv = sys.argv[2:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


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
    # Stopped after step 15: steps 13-15 are done but lost; the resume starts from step 12.
    cmd = train_cmd(demo_dir, cache_dir, killed, *common)
    stderr = tmp_path / "killed.stderr"
    with stderr.open("w") as err:
        proc = subprocess.Popen(
            [cmd[0], "-c", _STOPPED_CHILD, "15", *cmd[1:]],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            lines = []
            for line in proc.stdout:
                lines.append(line)
                if line.startswith("STOPPED"):
                    break
            assert lines and lines[-1] == "STOPPED 15\n", (
                "the run ended before it could be killed:\n" + stderr.read_text()[-3000:]
            )
            os.kill(proc.pid, signal.SIGKILL)
            assert proc.wait(timeout=60) == -signal.SIGKILL
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.stdout.close()
    assert latest_checkpoint(killed).name == "step_00000012"

    run_train(demo_dir, cache_dir, killed, *common, "resume=true")
    a, b = _weights(straight), _weights(killed)
    assert a.keys() == b.keys()
    diff = [k for k in a if not torch.equal(a[k], b[k])]
    assert not diff, f"resumed weights differ in {diff[:5]}"
    ema_a = load_file(straight / "checkpoints" / "last" / "ema.safetensors")
    ema_b = load_file(killed / "checkpoints" / "last" / "ema.safetensors")
    assert ema_a.keys() == ema_b.keys() and all(torch.equal(ema_a[k], ema_b[k]) for k in ema_a)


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
