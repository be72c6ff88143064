"""Two CPU processes on the gloo backend: torchrun end to end, and DDP's guarantees."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from .conftest import train_cmd

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_torchrun_two_ranks(demo_dir: Path, cache_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "ddp"
    cmd = train_cmd(
        demo_dir, cache_dir, out, "train.steps=4", "train.checkpoint_every=2", "train.log_every=1"
    )
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node=2",
        f"--master_port={_free_port()}",
        *cmd[1:],
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-6000:]
    meta = json.loads((out / "checkpoints" / "last" / "meta.json").read_text())
    assert meta["world_size"] == 2 and meta["step"] == 4
    assert proc.stdout.count("[train] 4 steps") == 2  # both ranks finished; only rank 0 saved
    assert (out / "checkpoints" / "last" / "model.safetensors").is_file()


def _ddp_worker(rank: int, port: int, demo_dir: str, cache_dir: str, queue: mp.Queue) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE="2",
        LOCAL_RANK=str(rank),
    )
    torch.set_num_threads(1)
    from mopa_rl.train.builders import (
        make_loss,
        make_optimizer,
        make_train_buffer,
        make_train_policy,
    )
    from mopa_rl.train.config import TrainConfig
    from mopa_rl.train.distributed import init_distributed, shutdown, wrap_model
    from mopa_rl.train.run import LossForward

    ctx = init_distributed("cpu")
    cfg = TrainConfig(out="unused")
    cfg.data.dir, cfg.data.cache_dir, cfg.data.batch_size, cfg.data.prefetch = (
        demo_dir,
        cache_dir,
        4,
        0,
    )
    buffer = make_train_buffer(cfg.data, ctx, progress=False)
    torch.manual_seed(0)  # same initial weights on both ranks (DDP also broadcasts rank 0's)
    policy = make_train_policy(cfg, buffer, ctx)
    model = wrap_model(LossForward(make_loss(policy, 123 + rank, ctx.device)), ctx)
    opt = make_optimizer(policy, cfg.optim)
    first = None
    for _ in range(2):
        batch = buffer.sample()
        first = batch["episode_id"].tolist() if first is None else first
        opt.zero_grad()
        model(batch)[0].backward()
        opt.step()
    flat = torch.cat([p.detach().flatten() for p in policy.parameters()])
    queue.put((rank, first, flat.sum().item(), flat.abs().sum().item()))
    dist.barrier()
    shutdown(ctx)


def test_ranks_sample_different_data_and_stay_in_sync(demo_dir: Path, cache_dir: Path) -> None:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    port = _free_port()
    procs = [
        ctx.Process(target=_ddp_worker, args=(r, port, str(demo_dir), str(cache_dir), queue))
        for r in range(2)
    ]
    for p in procs:
        p.start()
    results = sorted(queue.get(timeout=300) for _ in procs)
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    (_, ids0, s0, a0), (_, ids1, s1, a1) = results
    assert ids0 != ids1, "both ranks drew the same batch"
    assert s0 == s1 and a0 == a1, "gradients were not all-reduced: weights diverged"
