"""Structured configs of ``scripts/train.py`` (Hydra): a typo in any override fails at start-up.

Groups: ``model`` (:class:`~mopa_rl.models.config.PolicyConfig`, ``configs/model/``), ``data``
(:class:`TrainDataConfig`, ``configs/data/``), ``optim`` (:class:`OptimConfig`,
``configs/optim/``), ``experiment`` (presets over everything, ``configs/experiment/``). Optimizer
settings live apart from the model, as they should.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from mopa_rl.data.config import DemoBufferConfig
from mopa_rl.models.config import PolicyConfig
from mopa_rl.models.config import register_configs as register_model

__all__ = [
    "EvalDuringTrainingConfig",
    "LoggerConfig",
    "OptimConfig",
    "TrainConfig",
    "TrainDataConfig",
    "TrainLoopConfig",
    "register_train_configs",
]


@dataclass
class OptimConfig:
    """AdamW with linear warmup and cosine decay (the paper: AdamW, cosine decay)."""

    lr: float = 1e-4
    """Peak learning rate of the action head and query banks."""
    backbone_lr: float | None = None
    """Peak learning rate of the Qwen3-VL backbone (null: same as lr)."""
    weight_decay: float = 0.01
    """Decoupled weight decay, applied to matrices only (not to norms, biases or 1-D tensors)."""
    betas: list[float] = field(default_factory=lambda: [0.9, 0.95])
    eps: float = 1e-8
    warmup_steps: int = 1000
    min_lr_ratio: float = 0.05
    """Cosine floor as a fraction of the peak."""
    grad_clip: float = 1.0
    """Max global gradient norm (0 disables clipping)."""
    implementation: str = "auto"
    """AdamW kernel: ``fused`` (one kernel for all parameters), ``foreach`` (batched ops, the same
    bits as ``for_loop``), ``for_loop`` (one parameter at a time, torch's CPU default) or ``auto``:
    fused where every parameter is a plain CPU/CUDA float tensor, else torch's default. Fused
    gives the same update to float rounding (tiny model, one CPU thread: 2 ms against 13 ms a
    step for the loop; docs/results.md)."""
    ema_decay: float | None = None
    """EMA of the weights (e.g. 0.999); null disables it."""
    ema_warmup: bool = True
    """Ramp the EMA decay as ``min(ema_decay, (1 + n) / (10 + n))`` after ``n`` updates (as
    diffusers' ``EMAModel(use_ema_warmup)``/timm do), so a short run's EMA is not weighted towards
    its first, near-random weights (with a constant 0.999 they still weigh 8% after 2500 steps)."""


@dataclass
class TrainDataConfig(DemoBufferConfig):
    """The demo buffer, plus ``dir``: a folder of demo files (``scripts/make_demos.py`` output)."""

    paths: list[str] = field(default_factory=list)
    dir: str | None = None
    """Folder of ``.h5`` demo files or a LeRobot dataset folder (added to ``paths``)."""
    embodiment: str | None = None
    """Registry name, ``auto`` (from the files), or null: ``model.embodiment`` (the data follows
    the model, so ``model.embodiment=mopa_dual_arm`` alone selects a robot)."""


@dataclass
class TrainLoopConfig:
    steps: int = 100_000
    """Optimizer steps (the paper: 100k)."""
    checkpoint_every: int = 5000
    """Checkpoint period in steps (a checkpoint is also written at the end)."""
    keep_last: int = 2
    """Checkpoints kept on disk."""
    log_every: int = 50
    seed: int = 0
    device: str = "auto"
    """auto (GPU when present) | cpu | cuda."""
    amp: str = "auto"
    """auto (bf16 autocast on GPU, none on CPU) | bf16 | none."""
    distributed: str = "ddp"
    """ddp | fsdp (under torchrun; ignored for a single process)."""
    threads: int = 0
    """torch intra-op threads (0: torch's default)."""
    image_shift: int = 0
    """Random-shift augmentation of every training image by up to this many pixels (0: off)."""
    progress: bool = True


@dataclass
class EvalDuringTrainingConfig:
    """Periodic evaluation in the simulator while training (0 disables it)."""

    every: int = 0
    episodes: int = 5
    """Episodes per skill (one run)."""
    workers: int = 1
    max_steps: int = 200


@dataclass
class LoggerConfig:
    backend: str = "csv"
    """csv | tensorboard | wandb (TorchRL loggers)."""
    project: str = "mopa-rl"
    """wandb project."""


@dataclass
class TrainConfig:
    model: PolicyConfig = field(default_factory=PolicyConfig)
    data: TrainDataConfig = field(default_factory=TrainDataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainLoopConfig = field(default_factory=TrainLoopConfig)
    eval: EvalDuringTrainingConfig = field(default_factory=EvalDuringTrainingConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    suite: str = "MiniHAB-SetTable"
    """Suite evaluated during training (one policy per suite, as in the paper)."""
    out: str = MISSING
    """Run directory (checkpoints/, logs/, eval/)."""
    resume: bool = False
    """Continue from out/checkpoints/last (with ``seeds``: every seed's run)."""
    seeds: list[int] = field(default_factory=list)
    """Train the recipe once per training seed (``train.seed``), each into ``out/seed_<k>``,
    with ``out/seeds.json`` naming them (a seed set: ``scripts/evaluate.py`` evaluates every
    seed). Empty: one run with ``train.seed`` into ``out``."""
    jobs: int = 1
    """With ``seeds``: runs side by side (each its own process; ``train.threads=0`` then gives
    each ``cores // jobs`` torch threads). 1: one after another."""


def register_train_configs() -> None:
    """Register every schema the training config composes (idempotent)."""
    register_model()
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(group="data", name="train_data_schema", node=TrainDataConfig)
    cs.store(group="optim", name="optim_schema", node=OptimConfig)
