"""The state of one training run (policy, loss, optimizer, schedule, EMA, data) and its exact
save / load, shared by imitation training (:mod:`.loop`) and DAgger (:mod:`mopa_rl.online`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from mopa_rl.checkpoints import WEIGHTS, load_ema_state
from mopa_rl.data.augment import RandomShift

from .builders import (
    make_ema,
    make_loss,
    make_optimizer,
    make_train_buffer,
    make_train_policy,
)
from .checkpoint import (
    capture_rng_state,
    load_trainer_state,
    restore_rng_state,
    save_checkpoint,
)
from .config import TrainConfig
from .distributed import DistContext, barrier, shard_policy, wrap_model
from .schedule import WarmupCosine, make_scheduler

__all__ = ["LossForward", "TrainingRun"]


class LossForward(torch.nn.Module):
    """Loss as a module returning plain tensors, so DDP can track which parameters were used."""

    def __init__(self, loss: torch.nn.Module) -> None:
        super().__init__()
        self.loss = loss

    def forward(self, batch: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.loss(batch)
        return out["loss"], out["loss_man"], out["loss_mob"]


class TrainingRun:
    """Everything one training run holds; :meth:`save` / :meth:`load` cover exact resumption."""

    def __init__(self, cfg: TrainConfig, ctx: DistContext, run_dir: Path) -> None:
        self.cfg, self.ctx, self.run_dir = cfg, ctx, run_dir
        self.buffer = make_train_buffer(cfg.data, ctx, progress=cfg.train.progress, model=cfg.model)
        self.policy = make_train_policy(cfg, self.buffer, ctx)
        self.fsdp = ctx.distributed and cfg.train.distributed == "fsdp"
        if self.fsdp:
            if cfg.optim.ema_decay is not None:
                raise ValueError("optim.ema_decay is not supported with train.distributed=fsdp")
            shard_policy(self.policy)
        self.loss = make_loss(self.policy, cfg.train.seed * 1_000_003 + ctx.rank, ctx.device)
        self.model = wrap_model(LossForward(self.loss), ctx, cfg.train.distributed)
        self.optimizer = make_optimizer(self.policy, cfg.optim)
        self.scheduler = make_scheduler(
            self.optimizer, cfg.optim.warmup_steps, cfg.train.steps, cfg.optim.min_lr_ratio
        )
        self.peak_lrs = [
            g["initial_lr"] for g in self.optimizer.param_groups
        ]  # set by the scheduler
        self.ema = make_ema(self.policy, cfg.optim.ema_decay, cfg.optim.ema_warmup)
        # A CPU generator: the shifts are a few ints per sample, and drawing them on the GPU would
        # cost a device sync every step (they are read back to slice the images).
        self.augment = RandomShift(
            cfg.train.image_shift,
            torch.Generator().manual_seed(cfg.train.seed * 7_919 + ctx.rank),
        )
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
            "augment_generator": self.augment.generator.get_state(),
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
        if "augment_generator" in mine:  # absent in checkpoints written before augmentation
            self.augment.generator.set_state(mine["augment_generator"])
        restore_rng_state(mine["rng"])

    def load(self, ckpt: Path) -> None:
        from safetensors.torch import load_file

        state = load_trainer_state(ckpt)
        weights = load_file(ckpt / WEIGHTS)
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
        self._load_ema(ckpt)
        self.step = int(state["step"])
        self.logger_state = state.get("logger")

    def _load_ema(self, ckpt: Path) -> bool:
        """The checkpoint's EMA weights into this run's EMA; False when either has none."""
        ema = load_ema_state(ckpt)
        if self.ema is None or ema is None:
            return False
        self.ema.module.load_state_dict(
            {
                k[len("module.") :] if k.startswith("module.") else k: v
                for k, v in ema.items()
                if k != "n_averaged"
            },
            strict=True,
        )
        self.ema.n_averaged.fill_(int(ema["n_averaged"]))
        return True

    def start_from(self, ckpt: Path, *, optimizer: bool = True, ema: bool = True) -> None:
        """Continue another run's training in this one (fine-tuning, DAgger): its weights, its EMA
        weights and its AdamW moments, with this run's own schedule, data stream and step 0.

        The moments matter: a fresh AdamW's first updates are about ``lr`` per parameter whatever
        the gradient (bias-corrected ``m / sqrt(v)`` is close to +-1), which knocks a converged
        policy off before the fine-tuning data can steer it. ``optimizer=False`` starts fresh
        moments anyway (to compare); ``ema=False`` starts the average from the checkpoint's
        training weights rather than its EMA weights.
        """
        if self.fsdp:
            raise ValueError("start_from is not supported with train.distributed=fsdp")
        from safetensors.torch import load_file

        self.policy.load_state_dict(load_file(ckpt / WEIGHTS), strict=True)
        if optimizer:
            try:
                self.optimizer.load_state_dict(load_trainer_state(ckpt)["optimizer"])
            except (ValueError, KeyError) as err:
                raise ValueError(
                    f"{ckpt / 'trainer_state.pt'}: its optimizer state does not fit this model "
                    f"(another model config or optim.backbone_lr split?): {err}"
                ) from err
        self._apply_configured_schedule()
        if self.ema is not None and not (ema and self._load_ema(ckpt)):
            # No EMA wanted or none in the checkpoint: average from its weights on.
            self.ema.module.load_state_dict(self.policy.state_dict(), strict=True)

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
