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
from torch import nn

from .builders import (
    make_ema,
    make_logger,
    make_loss,
    make_optimizer,
    make_train_buffer,
    make_train_policy,
)
from .checkpoint import (
    capture_rng_state,
    clean_partial_checkpoints,
    latest_checkpoint,
    load_ema_state,
    load_trainer_state,
    restore_rng_state,
    save_checkpoint,
)
from .config import TrainConfig
from .distributed import (
    DistContext,
    barrier,
    init_distributed,
    mean_over_ranks,
    shard_policy,
    shutdown,
    wrap_model,
)
from .schedule import WarmupCosine, make_scheduler

__all__ = ["NonFiniteLossError", "TrainResult", "train"]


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


class _LossForward(nn.Module):
    """Loss as a module returning plain tensors, so DDP can track which parameters were used."""

    def __init__(self, loss: nn.Module) -> None:
        super().__init__()
        self.loss = loss

    def forward(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.loss(batch)
        return out["loss"], out["loss_man"], out["loss_mob"]


def _autocast(
    cfg: TrainConfig, device: torch.device
) -> Callable[[], contextlib.AbstractContextManager]:
    amp = cfg.train.amp
    if amp not in ("auto", "bf16", "none"):
        raise ValueError(f"train.amp must be auto|bf16|none, got {amp!r}")
    if amp == "none" or (amp == "auto" and device.type != "cuda"):
        return contextlib.nullcontext
    return lambda: torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def _progress(cfg: TrainConfig, ctx: DistContext, start: int) -> Any:
    from tqdm.auto import tqdm

    return tqdm(
        total=cfg.train.steps,
        initial=start,
        disable=not (cfg.train.progress and ctx.is_main),
        desc="train",
        unit="step",
        dynamic_ncols=True,
    )


class _Run:
    """Everything one training run holds; ``state()`` / ``load()`` cover exact resumption."""

    def __init__(self, cfg: TrainConfig, ctx: DistContext, run_dir: Path) -> None:
        self.cfg, self.ctx, self.run_dir = cfg, ctx, run_dir
        self.buffer = make_train_buffer(cfg.data, ctx, progress=cfg.train.progress)
        self.policy = make_train_policy(cfg, self.buffer, ctx)
        self.fsdp = ctx.distributed and cfg.train.distributed == "fsdp"
        if self.fsdp:
            if cfg.optim.ema_decay is not None:
                raise ValueError("optim.ema_decay is not supported with train.distributed=fsdp")
            shard_policy(self.policy)
        self.loss = make_loss(self.policy, cfg.train.seed * 1_000_003 + ctx.rank, ctx.device)
        self.model = wrap_model(_LossForward(self.loss), ctx, cfg.train.distributed)
        self.optimizer = make_optimizer(self.policy, cfg.optim)
        self.scheduler = make_scheduler(
            self.optimizer, cfg.optim.warmup_steps, cfg.train.steps, cfg.optim.min_lr_ratio
        )
        self.peak_lrs = [
            g["initial_lr"] for g in self.optimizer.param_groups
        ]  # set by the scheduler
        self.ema = make_ema(self.policy, cfg.optim.ema_decay)
        self.step = 0
        self.logger_state: dict[str, Any] | None = None

    def _full_states(self) -> tuple[dict[str, torch.Tensor] | None, dict[str, Any]]:
        """(model weights or None, optimizer state), gathered in full when the policy is sharded
        (collective: every rank must call it)."""
        if not self.fsdp:
            return None, self.optimizer.state_dict()
        from torch.distributed.checkpoint.state_dict import (
            StateDictOptions,
            get_model_state_dict,
            get_optimizer_state_dict,
        )

        opts = StateDictOptions(full_state_dict=True, cpu_offload=True)
        return (
            get_model_state_dict(self.policy, options=opts),
            get_optimizer_state_dict(self.policy, self.optimizer, options=opts),
        )

    def _rank_state(self) -> dict[str, Any]:
        """What differs between ranks: the sample stream, the loss noise, the RNGs."""
        return {
            "buffer": self.buffer.state_dict(),
            "loss_generator": self.loss.generator.get_state(),
            "rng": capture_rng_state(),
        }

    def _gather_rank_states(self) -> list[dict[str, Any]]:
        """Every rank's state, in rank order (collective in a distributed run)."""
        mine = self._rank_state()
        if not self.ctx.distributed:
            return [mine]
        states: list[Any] = [None] * self.ctx.world_size
        torch.distributed.all_gather_object(states, mine)
        return states

    def state(
        self, ranks: list[dict[str, Any]], optimizer_state: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        return {
            "optimizer": self.optimizer.state_dict()
            if optimizer_state is None
            else optimizer_state,
            "scheduler": self.scheduler.state_dict(),
            "ranks": ranks,
            "world_size": self.ctx.world_size,
            "logger": self.logger_state,
        }

    def _load_rank_state(self, state: dict[str, Any]) -> None:
        ranks, saved_world = state["ranks"], int(state["world_size"])
        if saved_world != self.ctx.world_size:
            raise ValueError(
                f"the checkpoint was written by {saved_world} rank(s), this run has {self.ctx.world_size}: "
                "each rank's sample stream cannot be continued exactly; resume with the same world size "
                "(or start a new run from the checkpoint's weights)"
            )
        mine = ranks[self.ctx.rank]
        self.buffer.load_state_dict(mine["buffer"])
        self.loss.generator.set_state(mine["loss_generator"])
        restore_rng_state(mine["rng"])

    def load(self, ckpt: Path) -> None:
        from safetensors.torch import load_file

        state = load_trainer_state(ckpt)
        weights = load_file(ckpt / "model.safetensors")
        if self.fsdp:
            from torch.distributed.checkpoint.state_dict import (
                StateDictOptions,
                set_model_state_dict,
                set_optimizer_state_dict,
            )

            opts = StateDictOptions(full_state_dict=True)
            set_model_state_dict(self.policy, weights, options=opts)
            set_optimizer_state_dict(self.policy, self.optimizer, state["optimizer"], options=opts)
        else:
            self.policy.load_state_dict(weights, strict=True)
            self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self._apply_configured_schedule()
        self._load_rank_state(state)
        ema = load_ema_state(ckpt)
        if self.ema is not None and ema is not None:
            self.ema.module.load_state_dict(
                {
                    k[len("module.") :] if k.startswith("module.") else k: v
                    for k, v in ema.items()
                    if k != "n_averaged"
                },
                strict=True,
            )
            self.ema.n_averaged.fill_(int(ema["n_averaged"]))
        self.step = int(state["step"])
        self.logger_state = state.get("logger")

    def _apply_configured_schedule(self) -> None:
        """After loading: the schedule follows the current config (peak learning rates, warmup,
        train.steps may change on resume); with an unchanged config this is a no-op."""
        o = self.cfg.optim
        sched = self.scheduler
        sched.lr_lambdas = [
            WarmupCosine(o.warmup_steps, self.cfg.train.steps, o.min_lr_ratio)
            for _ in sched.lr_lambdas
        ]
        sched.base_lrs = list(self.peak_lrs)
        for group, base, fn in zip(
            self.optimizer.param_groups, sched.base_lrs, sched.lr_lambdas, strict=True
        ):
            group["initial_lr"] = base
            group["lr"] = base * fn(sched.last_epoch)

    def ema_state(self) -> dict[str, torch.Tensor] | None:
        if self.ema is None:
            return None
        return {**self.ema.module.state_dict(), "n_averaged": self.ema.n_averaged.detach().clone()}

    def save(self, meta: dict[str, Any]) -> Path | None:
        path = None
        weights, optimizer_state = self._full_states()
        ranks = self._gather_rank_states()
        if self.ctx.is_main:
            path = save_checkpoint(
                self.run_dir,
                self.step,
                policy=self.policy,
                policy_state=weights,
                trainer_state=self.state(ranks, optimizer_state),
                ema_state=self.ema_state(),
                meta=meta,
                keep_last=self.cfg.train.keep_last,
            )
        barrier(self.ctx)
        return path


def _batches(buffer: Any, device: torch.device, timer: list[float]) -> Iterator[TensorDictBase]:
    """Endless batches on ``device``; ``timer[0]`` accumulates the time spent waiting for data."""
    while True:
        t = time.perf_counter()
        batch = buffer.sample().to(device, non_blocking=True)
        timer[0] += time.perf_counter() - t
        yield batch


def _check_finite(
    step: int, losses: tuple[torch.Tensor, ...], run: _Run, batch: TensorDictBase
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
    run = _Run(cfg, ctx, run_dir)
    if cfg.resume and last is not None:
        run.load(last)
    meta = {
        "config": OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True),
        "world_size": ctx.world_size,
    }
    if ctx.is_main:
        (run_dir / "config.json").write_text(json.dumps(meta["config"], indent=1))
    logger = make_logger(cfg, run_dir, run.logger_state) if ctx.is_main else None
    autocast = _autocast(cfg, ctx.device)
    wait = [0.0]
    batches = _batches(run.buffer, ctx.device, wait)
    bar = _progress(cfg, ctx, run.step)
    t0, start_step, loss_value = time.perf_counter(), run.step, float("nan")
    run.model.train()
    while run.step < cfg.train.steps:
        batch = next(batches)
        with autocast():
            losses = run.model(batch)
        _check_finite(run.step, losses, run, batch)
        run.optimizer.zero_grad(set_to_none=True)
        losses[0].backward()
        grad_norm = (
            torch.nn.utils.clip_grad_norm_(run.policy.parameters(), cfg.optim.grad_clip)
            if cfg.optim.grad_clip > 0
            else torch.tensor(float("nan"))
        )
        run.optimizer.step()
        run.scheduler.step()
        if run.ema is not None:
            run.ema.update_parameters(run.policy)
        run.step += 1
        loss_value = float(losses[0].detach())
        bar.update(1)
        if run.step % cfg.train.log_every == 0 or run.step == cfg.train.steps:
            metrics = {
                "train/loss": mean_over_ranks(losses[0].detach(), ctx).item(),
                "train/loss_man": mean_over_ranks(losses[1].detach(), ctx).item(),
                "train/loss_mob": mean_over_ranks(losses[2].detach(), ctx).item(),
                "train/grad_norm": float(grad_norm),
                "train/lr": run.scheduler.get_last_lr()[-1],
            }
            elapsed = max(time.perf_counter() - t0, 1e-9)
            metrics["train/samples_per_s"] = (
                (run.step - start_step) * cfg.data.batch_size * ctx.world_size / elapsed
            )
            metrics["train/data_wait_share"] = wait[0] / elapsed
            bar.set_postfix(
                loss=f"{metrics['train/loss']:.4f}", sps=f"{metrics['train/samples_per_s']:.0f}"
            )
            if logger is not None:
                for k, v in metrics.items():
                    logger.log_scalar(k, v, step=run.step)
                run.logger_state = logger.state_dict() if hasattr(logger, "state_dict") else None
        if cfg.eval.every and run.step % cfg.eval.every == 0 and ctx.is_main:
            _evaluate_during_training(cfg, run, logger)
        if run.step % cfg.train.checkpoint_every == 0 and run.step < cfg.train.steps:
            run.save(meta)
    bar.close()
    elapsed = max(time.perf_counter() - t0, 1e-9)
    final = run.save(meta)
    final = final or latest_checkpoint(run_dir)
    return TrainResult(
        run_dir=run_dir,
        steps=run.step,
        last_checkpoint=final,
        final_loss=loss_value,
        samples_per_s=(run.step - start_step) * cfg.data.batch_size * ctx.world_size / elapsed,
        data_wait_share=wait[0] / elapsed,
    )


def _evaluate_during_training(cfg: TrainConfig, run: _Run, logger: Any) -> None:
    """A short evaluation in the simulator (one run of ``eval.episodes`` per skill)."""
    from mopa_rl.eval.protocol import evaluate_module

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
