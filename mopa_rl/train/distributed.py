"""Multi-process training through ``torchrun``: process group, devices, DDP / FSDP wrapping.

Launch with ``torchrun --nproc_per_node=G scripts/train.py ...`` (add ``--nnodes``,
``--node_rank``, ``--rdzv_endpoint`` for several machines). Each rank samples its own data (its
sampler is seeded with ``seed + rank``), gradients are all-reduced by DDP (or sharded by FSDP),
and rank 0 alone logs and writes checkpoints. Without torchrun the same code runs as one process.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import torch
import torch.distributed as dist
from torch import nn

__all__ = [
    "DistContext",
    "barrier",
    "init_distributed",
    "mean_over_ranks",
    "shard_policy",
    "shutdown",
    "unwrap",
    "wrap_model",
]


@dataclass(frozen=True)
class DistContext:
    """Where this process sits in the job."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str = "auto") -> DistContext:
    """Join the process group torchrun set up (``WORLD_SIZE`` > 1), else a single process.

    Args:
        device: ``"auto"`` (this rank's GPU when there is one, else CPU), ``"cpu"`` or ``"cuda"``.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() if device == "auto" else device.startswith("cuda")
    if use_cuda and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} but torch sees no GPU")
    dev = torch.device("cuda", local) if use_cuda else torch.device("cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    return DistContext(rank=rank, world_size=world, local_rank=local, device=dev)


def shard_policy(policy: nn.Module) -> nn.Module:
    """FSDP2: shard each transformer layer of the backbone, then the rest of the policy as one unit
    (for the 2B backbone on GPUs too small to hold a full replica plus optimizer state)."""
    from torch.distributed.fsdp import fully_shard, register_fsdp_forward_method

    for module in policy.modules():
        if type(module).__name__.endswith(("DecoderLayer", "VisionBlock")):
            fully_shard(module)
    fully_shard(policy)
    # The loss calls encode/velocity, not forward: the root's parameters must be gathered then too.
    for method in ("encode", "velocity", "sample_chunk"):
        if hasattr(policy, method):
            register_fsdp_forward_method(policy, method)
    return policy


def wrap_model(model: nn.Module, ctx: DistContext, strategy: str = "ddp") -> nn.Module:
    """DDP (every rank holds the whole model; gradients all-reduced) or FSDP (the policy inside
    ``model`` must already be sharded with :func:`shard_policy`). Identity for one process."""
    if strategy not in ("ddp", "fsdp"):
        raise ValueError(f"distributed strategy must be 'ddp' or 'fsdp', got {strategy!r}")
    if not ctx.distributed or strategy == "fsdp":
        return model
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    # Frozen parts (e.g. a frozen vision tower) and ablations leave some parameters unused.
    return nn.parallel.DistributedDataParallel(model, device_ids=ids, find_unused_parameters=True)


def unwrap(model: nn.Module) -> nn.Module:
    """The policy inside a DDP wrapper (FSDP2 keeps the module itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def mean_over_ranks(value: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Average a scalar over ranks (for logging)."""
    if not ctx.distributed:
        return value
    value = value.detach().clone().to(ctx.device)
    dist.all_reduce(value, op=dist.ReduceOp.SUM)
    return value / ctx.world_size


def barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        dist.barrier()


def shutdown(ctx: DistContext) -> None:
    if ctx.distributed and dist.is_initialized():
        dist.destroy_process_group()
