"""The imitation training loop: sample chunks, coupled flow-matching loss, AdamW step.

``train(cfg)`` is the whole job behind ``scripts/train.py``. Resumption is exact on CPU: a run
killed at any moment and restarted with ``resume=true`` continues from its last checkpoint with
the same weights, optimizer and scheduler state, sample stream, loss noise and RNG states, and
ends with the weights of an uninterrupted run.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from tqdm.auto import tqdm

from mopa_rl.checkpoints import RUN_CONFIG, latest_checkpoint
from mopa_rl.eval.protocol import evaluate_module

from .builders import make_logger
from .checkpoint import clean_partial_checkpoints
from .config import TrainConfig
from .curves import plot_loss_curve
from .distributed import DistContext, barrier, init_distributed, mean_over_ranks, shutdown
from .run import TrainingRun

__all__ = ["FitStats", "NonFiniteLossError", "TrainResult", "fit", "train"]


class NonFiniteLossError(FloatingPointError):
    """The loss became NaN/inf; the run stopped and its last good checkpoint is kept."""


@dataclass
class TrainResult:
    run_dir: Path
    steps: int
    last_checkpoint: Path
    final_loss: float
    samples_per_s: float
    data_wait_share: float


def _autocast(
    cfg: TrainConfig, device: torch.device
) -> Callable[[], contextlib.AbstractContextManager]:
    amp = cfg.train.amp
    if amp not in ("auto", "bf16", "none"):
        raise ValueError(f"train.amp must be auto|bf16|none, got {amp!r}")
    if amp == "none" or (amp == "auto" and device.type != "cuda"):
        return contextlib.nullcontext
    return lambda: torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def _progress(cfg: TrainConfig, ctx: DistContext, start: int, until: int) -> Any:
    return tqdm(
        total=until,
        initial=start,
        disable=not (cfg.train.progress and ctx.is_main),
        desc="train",
        unit="step",
        dynamic_ncols=True,
    )


def _batches(buffer: Any, device: torch.device, timer: list[float]) -> Iterator[TensorDictBase]:
    """Endless batches on ``device``; ``timer[0]`` accumulates the time spent waiting for data."""
    while True:
        t = time.perf_counter()
        batch = buffer.sample().to(device, non_blocking=True)
        timer[0] += time.perf_counter() - t
        yield batch


def _check_finite(
    step: int, losses: tuple[torch.Tensor, ...], run: TrainingRun, batch: TensorDictBase
) -> None:
    if all(torch.isfinite(x).all() for x in losses):
        return
    last = latest_checkpoint(run.run_dir)
    trace = run.buffer.trace(batch.cpu())[:4]
    raise NonFiniteLossError(
        f"step {step}: loss={losses[0].item()} (loss_man={losses[1].item()}, loss_mob={losses[2].item()}) is not finite; "
        f"training stopped without saving. Last good checkpoint: {last or 'none yet'}. "
        f"First rows of the batch: {trace}. Lower optim.lr, check the demos' statistics, or resume from the checkpoint."
    )


def train(cfg: TrainConfig | Any) -> TrainResult:
    """Run (or resume) imitation training as configured; returns where things were written."""
    if not isinstance(cfg, TrainConfig):
        cfg = OmegaConf.to_object(cfg)
    ctx = init_distributed(cfg.train.device)
    try:
        return _train(cfg, ctx)
    finally:
        shutdown(ctx)


@dataclass
class FitStats:
    steps: int
    final_loss: float
    samples_per_s: float
    data_wait_share: float


def _update(
    run: TrainingRun, batch: TensorDictBase, autocast: Callable
) -> tuple[tuple[torch.Tensor, ...], torch.Tensor]:
    """One optimizer step; returns the loss terms and the gradient norm."""
    with autocast():
        losses = run.model(batch)
    _check_finite(run.step, losses, run, batch)
    run.optimizer.zero_grad(set_to_none=True)
    losses[0].backward()
    clip = run.cfg.optim.grad_clip
    grad_norm = (
        torch.nn.utils.clip_grad_norm_(run.policy.parameters(), clip)
        if clip > 0
        else torch.tensor(float("nan"))
    )
    run.optimizer.step()
    run.scheduler.step()
    if run.ema is not None:
        run.ema.update_parameters(run.policy)
    run.step += 1
    return losses, grad_norm


def fit(run: TrainingRun, until: int, logger: Any, meta: dict[str, Any]) -> FitStats:
    """Train ``run`` until step ``until``: logging every ``train.log_every`` steps, evaluating every
    ``eval.every``, checkpointing every ``train.checkpoint_every`` (the caller saves the end)."""
    cfg, ctx = run.cfg, run.ctx
    autocast = _autocast(cfg, ctx.device)
    wait = [0.0]
    batches = _batches(run.buffer, ctx.device, wait)
    bar = _progress(cfg, ctx, run.step, until)
    t0, start, loss_value = time.perf_counter(), run.step, float("nan")

    def rate():
        return (
            (run.step - start)
            * cfg.data.batch_size
            * ctx.world_size
            / max(time.perf_counter() - t0, 1e-9)
        )

    run.model.train()
    while run.step < until:
        losses, grad_norm = _update(run, run.augment(next(batches)), autocast)
        loss_value = float(losses[0].detach())
        bar.update(1)
        if run.step % cfg.train.log_every == 0 or run.step == until:
            metrics = {
                "train/loss": mean_over_ranks(losses[0].detach(), ctx).item(),
                "train/loss_man": mean_over_ranks(losses[1].detach(), ctx).item(),
                "train/loss_mob": mean_over_ranks(losses[2].detach(), ctx).item(),
                "train/grad_norm": float(grad_norm),
                "train/lr": run.scheduler.get_last_lr()[-1],
                "train/samples_per_s": rate(),
                "train/data_wait_share": wait[0] / max(time.perf_counter() - t0, 1e-9),
            }
            bar.set_postfix(
                loss=f"{metrics['train/loss']:.4f}", sps=f"{metrics['train/samples_per_s']:.0f}"
            )
            if logger is not None:
                for k, v in metrics.items():
                    logger.log_scalar(k, v, step=run.step)
                run.logger_state = logger.state_dict() if hasattr(logger, "state_dict") else None
        if cfg.eval.every and run.step % cfg.eval.every == 0 and ctx.is_main:
            _evaluate_during_training(cfg, run, logger)
        if run.step % cfg.train.checkpoint_every == 0 and run.step < until:
            run.save(meta)
    bar.close()
    return FitStats(
        run.step - start, loss_value, rate(), wait[0] / max(time.perf_counter() - t0, 1e-9)
    )


def run_meta(cfg: TrainConfig, ctx: DistContext) -> dict[str, Any]:
    """What a checkpoint records about the run (its resolved config, the world size)."""
    return {
        "config": OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True),
        "world_size": ctx.world_size,
    }


def _train(cfg: TrainConfig, ctx: DistContext) -> TrainResult:
    if cfg.train.threads:
        torch.set_num_threads(cfg.train.threads)
    run_dir = Path(cfg.out)
    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        clean_partial_checkpoints(run_dir)
    barrier(ctx)
    last = latest_checkpoint(run_dir)
    if last is not None and not cfg.resume:
        raise FileExistsError(
            f"{run_dir} already holds a run (last checkpoint {last}); pass resume=true to continue it or choose another out="
        )
    torch.manual_seed(cfg.train.seed + ctx.rank)
    run = TrainingRun(cfg, ctx, run_dir)
    if cfg.resume and last is not None:
        run.load(last)
    meta = run_meta(cfg, ctx)
    if ctx.is_main:
        (run_dir / RUN_CONFIG).write_text(json.dumps(meta["config"], indent=1))
    logger = make_logger(cfg, run_dir, run.logger_state) if ctx.is_main else None
    stats = fit(run, cfg.train.steps, logger, meta)
    final = run.save(meta) or latest_checkpoint(run_dir)
    if ctx.is_main:
        plot_loss_curve(run_dir)  # RUN/loss.png
    return TrainResult(
        run_dir, run.step, final, stats.final_loss, stats.samples_per_s, stats.data_wait_share
    )


def _evaluate_during_training(cfg: TrainConfig, run: TrainingRun, logger: Any) -> None:
    """A short evaluation in the simulator (one run of ``eval.episodes`` per skill)."""
    policy = run.ema.module if run.ema is not None else run.policy
    was_training = policy.training
    policy.eval()
    try:
        report = evaluate_module(
            policy,
            suite=cfg.suite,
            runs=1,
            episodes=cfg.eval.episodes,
            max_steps=cfg.eval.max_steps,
            out_dir=run.run_dir / "eval" / f"step_{run.step:08d}",
        )
    finally:
        policy.train(was_training)
    if logger is not None:
        logger.log_scalar("eval/success_mean", report.mean, step=run.step)
        for s in report.skills:
            logger.log_scalar(f"eval/{s.skill}", s.mean, step=run.step)
    if not math.isfinite(report.mean):
        raise FloatingPointError(
            f"evaluation at step {run.step} produced a non-finite success rate"
        )
