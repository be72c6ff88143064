"""Two CPU processes on the gloo backend: torchrun end to end, DDP's and FSDP's guarantees.

No test picks a port: torchrun's standalone rendezvous binds port 0 and shares its store with the
workers, and the spawned ranks meet through a file store in the test's temporary folder."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from queue import Empty

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from .conftest import train_cmd

pytestmark = pytest.mark.slow


def test_torchrun_two_ranks(demo_dir: Path, cache_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "ddp"
    cmd = train_cmd(
        demo_dir, cache_dir, out, "train.steps=4", "train.checkpoint_every=2", "train.log_every=1"
    )
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",  # rendezvous on a port the OS picks and torchrun keeps bound
        "--nproc_per_node=2",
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


def _join(rank: int, store: str) -> None:
    """Join the two-rank gloo group through a file store (``init_distributed`` then finds the
    group initialised and reads rank and world size from the environment, as under torchrun)."""
    os.environ.update(RANK=str(rank), WORLD_SIZE="2", LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=2)


def _spawn_two(target, tmp_path: Path, *args) -> list:
    """Run ``target(rank, store, *args, queue)`` on two spawned ranks; their queue items by rank."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    store = str(tmp_path / "rendezvous")
    procs = [ctx.Process(target=target, args=(r, store, *args, queue)) for r in range(2)]
    for p in procs:
        p.start()
    results, deadline = [], time.monotonic() + 600  # a guard against a hang, not a sync point
    try:
        while len(results) < len(procs):
            try:
                results.append(queue.get(timeout=2))
            except Empty:
                failed = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
                assert not failed, f"a rank failed (exit codes {failed}); see its stderr above"
                assert time.monotonic() < deadline, "the ranks hung"
        for p in procs:
            p.join(timeout=60)
            assert p.exitcode == 0
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
    return sorted(results)


def _tiny_cfg(demo_dir: str, cache_dir: str, out: str = "unused"):
    from mopa_rl.train.config import TrainConfig

    cfg = TrainConfig(out=out)
    cfg.data.dir, cfg.data.cache_dir, cfg.data.batch_size, cfg.data.prefetch = (
        demo_dir,
        cache_dir,
        4,
        0,
    )
    return cfg


def _ddp_worker(rank: int, store: str, demo_dir: str, cache_dir: str, queue: mp.Queue) -> None:
    _join(rank, store)
    from mopa_rl.train.builders import (
        make_loss,
        make_optimizer,
        make_train_buffer,
        make_train_policy,
    )
    from mopa_rl.train.distributed import init_distributed, shutdown, wrap_model
    from mopa_rl.train.run import LossForward

    ctx = init_distributed("cpu")
    cfg = _tiny_cfg(demo_dir, cache_dir)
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


def test_ranks_sample_different_data_and_stay_in_sync(
    demo_dir: Path, cache_dir: Path, tmp_path: Path
) -> None:
    results = _spawn_two(_ddp_worker, tmp_path, str(demo_dir), str(cache_dir))
    (_, ids0, s0, a0), (_, ids1, s1, a1) = results
    assert ids0 != ids1, "both ranks drew the same batch"
    assert s0 == s1 and a0 == a1, "gradients were not all-reduced: weights diverged"


def _full_weights(policy: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Every rank's copy of the whole (unsharded) state dict."""
    from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

    opts = StateDictOptions(full_state_dict=True, cpu_offload=False)
    return {k: v.detach().clone() for k, v in get_model_state_dict(policy, options=opts).items()}


def _fsdp_worker(
    rank: int, store: str, demo_dir: str, cache_dir: str, out: str, queue: mp.Queue
) -> None:
    _join(rank, store)
    from safetensors.torch import load_file
    from torch.distributed.fsdp import FSDPModule
    from torch.distributed.tensor import DTensor

    from mopa_rl.train.builders import make_loss, make_optimizer, make_train_policy
    from mopa_rl.train.distributed import init_distributed, shutdown
    from mopa_rl.train.loop import _update
    from mopa_rl.train.run import LossForward, TrainingRun

    ctx = init_distributed("cpu")
    cfg = _tiny_cfg(demo_dir, cache_dir, out)
    cfg.train.distributed, cfg.optim.ema_decay = "fsdp", 0.9
    cfg.optim.lr, cfg.optim.warmup_steps = 1e-3, 0  # a first step that visibly moves the weights
    try:
        TrainingRun(cfg, ctx, Path(out))
        refusal = None
    except ValueError as err:
        refusal = str(err)
    cfg.optim.ema_decay = None
    torch.manual_seed(rank)  # as train() seeds each rank: the shards come from different inits
    run = TrainingRun(cfg, ctx, Path(out))
    policy = run.policy
    sharded = sorted(type(m).__name__ for m in policy.modules() if isinstance(m, FSDPModule))
    bb = policy.perception.backbone.config
    layers = (bb.text_config.num_hidden_layers, bb.vision_config.depth)
    local = sum(p.to_local().numel() for p in policy.parameters() if isinstance(p, DTensor))
    total = sum(p.numel() for p in policy.parameters())
    w0 = _full_weights(policy)

    # The expectation, by hand: an unsharded copy of the same weights on each rank, its gradient
    # averaged over the ranks, clipped to optim.grad_clip, one AdamW step at the run's lr.
    ref = make_train_policy(cfg, run.buffer, ctx)
    ref.load_state_dict(w0, strict=True)
    ref_loss = make_loss(ref, 0, ctx.device)
    ref_loss.generator.set_state(run.loss.generator.get_state())
    batch = run.buffer.sample()  # each rank its own batch
    lrs = [g["lr"] for g in run.optimizer.param_groups]
    rng = torch.get_rng_state()
    _, grad_norm = _update(run, batch, contextlib.nullcontext)
    torch.set_rng_state(rng)
    LossForward(ref_loss)(batch)[0].backward()
    for p in ref.parameters():
        if p.grad is not None:
            dist.all_reduce(p.grad)
            p.grad /= 2
    ref_norm = torch.nn.utils.clip_grad_norm_(ref.parameters(), cfg.optim.grad_clip)
    opt = make_optimizer(ref, cfg.optim)
    for group, lr in zip(opt.param_groups, lrs, strict=True):
        group["lr"] = lr
    opt.step()
    w1, expected = _full_weights(policy), ref.state_dict()
    moved = max((w1[k].float() - w0[k].float()).abs().max().item() for k in w1)
    diff = max((w1[k] - expected[k]).abs().max().item() for k in expected)
    saved = run.save({})  # gathers the full weights; rank 0 writes them
    saved_diff = None
    if rank == 0:
        on_disk = load_file(saved / "model.safetensors")
        saved_diff = max((on_disk[k] - expected[k]).abs().max().item() for k in expected)
    result = (refusal, sharded, layers, local, total, moved, diff, saved_diff)
    queue.put((rank, result, float(grad_norm), float(ref_norm)))
    dist.barrier()
    shutdown(ctx)


def test_fsdp_shards_the_policy_and_trains_as_averaged_gradients_would(
    demo_dir: Path, cache_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "fsdp"
    results = _spawn_two(_fsdp_worker, tmp_path, str(demo_dir), str(cache_dir), str(out))
    for rank, (refusal, sharded, layers, local, total, moved, diff, _), norm, ref_norm in results:
        assert refusal == "optim.ema_decay is not supported with train.distributed=fsdp"
        # each transformer layer of the backbone is its own unit, then the whole policy (FSDP2
        # prefixes the class names)
        text, vision = layers
        assert sharded == sorted(
            ["FSDPMoPAPolicy"]
            + ["FSDPQwen3VLTextDecoderLayer"] * text
            + ["FSDPQwen3VLVisionBlock"] * vision
        )
        assert local < 0.6 * total, f"rank {rank} holds {local} of {total} parameters"
        assert moved > 5e-4  # AdamW's first step moves a weight by about lr
        assert diff < 1e-5, f"rank {rank}: FSDP's step differs from the averaged step by {diff}"
        assert norm == pytest.approx(ref_norm, rel=1e-5)
    assert results[0][1][7] < 1e-5, "the checkpoint does not hold the gathered weights"
    assert json.loads((out / "checkpoints" / "last" / "meta.json").read_text())["step"] == 1
