"""``make_*`` factories of the training run: buffer, policy, loss, optimizer, EMA, logger."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from torchrl.record.loggers import get_logger

from mopa_rl.data import DemoReplayBuffer, make_demo_buffer
from mopa_rl.models import FlowPolicy, make_policy
from mopa_rl.models.config import PolicyConfig
from mopa_rl.objectives import CoupledFlowMatchingLoss

from .config import OptimConfig, TrainConfig, TrainDataConfig
from .distributed import DistContext

__all__ = ["make_ema", "make_logger", "make_optimizer", "make_train_buffer", "make_train_policy"]


def demo_paths(cfg: TrainDataConfig) -> list[str]:
    """``data.paths`` plus ``data.dir``; an empty list is an error that says what to pass."""
    paths = list(cfg.paths)
    if cfg.dir is not None:
        if not Path(cfg.dir).is_dir():
            raise FileNotFoundError(f"data.dir={cfg.dir!r} is not a directory")
        paths.append(cfg.dir)
    if not paths:
        raise ValueError(
            "no demonstrations: set data.dir=DIR (a folder of .h5 files) or data.paths=[...]"
        )
    return paths


def make_train_buffer(
    cfg: TrainDataConfig,
    ctx: DistContext,
    *,
    progress: bool = True,
    model: PolicyConfig | None = None,
) -> DemoReplayBuffer:
    """The demo buffer; each rank draws its own stream (seed + rank).

    With ``model`` and ``data.cameras`` unset, the buffer stores the cameras the model reads:
    none for the state-only baseline, so it neither converts nor samples pixels. With
    ``data.embodiment`` unset the demos are read as ``model.embodiment`` (``auto`` without a model),
    set in ``cfg`` in place so that the run's recorded config names the embodiment it read.
    """
    if cfg.embodiment is None:
        cfg.embodiment = model.embodiment if model is not None else "auto"
    kwargs = {k: v for k, v in asdict(cfg).items() if k not in ("dir", "paths")}
    if kwargs["cameras"] is None and model is not None and model.architecture == "state_mlp":
        kwargs["cameras"] = []
    kwargs.update(
        paths=demo_paths(cfg), seed=cfg.seed + ctx.rank, progress=progress and ctx.is_main
    )
    if ctx.distributed and not ctx.is_main:
        # Rank 0 converts (and caches) first; the others then open the finished cache entry.
        torch.distributed.barrier()
        return make_demo_buffer(**kwargs)
    buffer = make_demo_buffer(**kwargs)
    if ctx.distributed:
        torch.distributed.barrier()
    return buffer


def match_model_to_data(model: PolicyConfig, buffer: DemoReplayBuffer) -> None:
    """Check ``model`` against the demos, in place: ``model.state_dim`` null takes the demos';
    any other disagreement (embodiment, state size) is an error naming both values."""
    meta = buffer.meta
    if meta.embodiment != model.embodiment:
        raise ValueError(
            f"model.embodiment={model.embodiment!r} but the demos in {meta.path} are of embodiment "
            f"{meta.embodiment!r}: set model.embodiment={meta.embodiment} (the data follows it) "
            "or point data.dir at demos of that robot"
        )
    if model.state_dim is None:
        model.state_dim = meta.state_dim
    elif model.state_dim != meta.state_dim:
        raise ValueError(
            f"model.state_dim={model.state_dim} but the demos' state in {meta.path} has "
            f"{meta.state_dim} entries: set model.state_dim={meta.state_dim} "
            "(or null to take the demos')"
        )


def make_train_policy(cfg: TrainConfig, buffer: DemoReplayBuffer, ctx: DistContext) -> FlowPolicy:
    """The policy, with the buffer's normalization statistics, on this rank's device.

    ``cfg.model`` is first matched to the demos (:func:`match_model_to_data`), so the run's
    recorded config holds the state size it was built with.
    """
    match_model_to_data(cfg.model, buffer)
    policy = make_policy(cfg.model, norm_stats=buffer.norm_stats)
    return policy.to(ctx.device)


def make_loss(policy: FlowPolicy, seed: int, device: torch.device) -> CoupledFlowMatchingLoss:
    """The coupled flow-matching loss with its own generator (saved in checkpoints)."""
    gen = torch.Generator(device=device).manual_seed(seed)
    return CoupledFlowMatchingLoss(policy, generator=gen)


def _is_backbone(name: str) -> bool:
    return name.startswith("perception.backbone.")


def make_optimizer(policy: nn.Module, cfg: OptimConfig) -> torch.optim.AdamW:
    """AdamW with four groups: {backbone, rest} x {decayed matrices, undecayed vectors}."""
    groups: dict[tuple[bool, bool], list[nn.Parameter]] = {}
    for name, p in policy.named_parameters():
        if p.requires_grad:
            groups.setdefault((_is_backbone(name), p.ndim >= 2), []).append(p)
    backbone_lr = cfg.backbone_lr if cfg.backbone_lr is not None else cfg.lr
    param_groups = [
        {
            "params": params,
            "lr": backbone_lr if is_bb else cfg.lr,
            "weight_decay": cfg.weight_decay if decayed else 0.0,
        }
        for (is_bb, decayed), params in sorted(groups.items())
    ]
    if not param_groups:
        raise ValueError("the policy has no trainable parameters (is the whole model frozen?)")
    kernel = _adamw_kernel(cfg.implementation, [p for g in param_groups for p in g["params"]])
    return torch.optim.AdamW(param_groups, lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps, **kernel)


_ADAMW_KERNELS = ("auto", "fused", "foreach", "for_loop")


def _adamw_kernel(name: str, params: list[nn.Parameter]) -> dict[str, bool]:
    """AdamW's ``fused`` / ``foreach`` flags for ``optim.implementation``."""
    if name not in _ADAMW_KERNELS:
        raise ValueError(f"optim.implementation must be one of {_ADAMW_KERNELS}, got {name!r}")
    if name == "auto":
        # Sharded parameters (FSDP's DTensors) and other subclasses keep torch's own choice.
        plain = all(
            type(p) is nn.Parameter and p.device.type in ("cpu", "cuda") and p.is_floating_point()
            for p in params
        )
        return {"fused": True} if plain else {}
    if name == "fused":
        return {"fused": True}
    return {"foreach": name == "foreach"}


def ema_decay_at(decay: float, n_averaged: int, warmup: bool) -> float:
    """The EMA decay of the update after ``n_averaged`` averaged states (see ``optim.ema_warmup``)."""
    return min(decay, (1.0 + n_averaged) / (10.0 + n_averaged)) if warmup else decay


def _warmup_ema_fn(decay: float) -> Callable[..., None]:
    @torch.no_grad()
    def update(averaged: list[Tensor], current: list[Tensor], n_averaged: Tensor) -> None:
        # AveragedModel copies at the first update (n_averaged = 0) and calls this from n = 1 with
        # one dtype per call; integer and bool buffers (masks, counters) take the current value.
        if averaged[0].is_floating_point() or averaged[0].is_complex():
            torch._foreach_lerp_(
                averaged, current, 1.0 - ema_decay_at(decay, int(n_averaged), True)
            )
        else:
            torch._foreach_copy_(averaged, current)

    return update


def make_ema(policy: nn.Module, decay: float | None, warmup: bool = True) -> AveragedModel | None:
    """EMA of the weights and buffers (``None`` when ``decay`` is None); ``warmup``: the decay
    ramps up as :func:`ema_decay_at`."""
    if decay is None:
        return None
    if not 0.0 < decay < 1.0:
        raise ValueError(f"optim.ema_decay must be in (0, 1), got {decay}")
    fn = _warmup_ema_fn(decay) if warmup else get_ema_multi_avg_fn(decay)
    return AveragedModel(policy, multi_avg_fn=fn, use_buffers=True)


def make_logger(cfg: TrainConfig, run_dir: Path, state: dict[str, Any] | None) -> Any:
    """A TorchRL logger in ``<run>/logs`` (resumed from ``state`` when continuing a run)."""
    backend = cfg.logger.backend
    if backend not in ("csv", "tensorboard", "wandb"):
        raise ValueError(f"logger.backend must be csv|tensorboard|wandb, got {backend!r}")
    if state is not None:
        # TorchRL restores the folder it saved (an absolute path): a run that was moved or copied
        # before resuming would go on logging into the old run's folder. The experiment name is
        # kept, so the moved folder's files are continued.
        state = {**state, "log_dir": os.path.abspath(run_dir / "logs")}
    kwargs: dict[str, Any] = {}
    if backend == "wandb":
        kwargs["wandb_kwargs"] = {"project": cfg.logger.project, "dir": str(run_dir)}
    return get_logger(backend, str(run_dir / "logs"), run_dir.name, state_dict=state, **kwargs)
