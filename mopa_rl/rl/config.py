"""``scripts/rl.py``'s settings (the Hydra schema ``rl_schema``)."""

from __future__ import annotations

from dataclasses import dataclass

from omegaconf import MISSING

__all__ = ["RLConfig"]


@dataclass
class RLConfig:
    checkpoint: str = MISSING
    """The imitation start: a training run (its newest checkpoint, EMA weights), a checkpoint
    or a policy folder."""
    out: str = MISSING
    suite: str = "MiniHAB-SetTable"
    """Suite or single env id (the skills collected and evaluated)."""
    iterations: int = 50
    """PPO iterations (collect, then update)."""
    decisions_per_iteration: int = 512
    """Decisions (replanning steps, ``n_exec`` env steps each) collected per iteration, over all
    workers."""
    epochs: int = 4
    minibatch_size: int = 128
    lr: float = 1.0e-5
    """Adam's rate for the policy's velocity field (chosen on validation, docs/results.md
    2026-12-25: 3e-5 collapsed a state-only policy within 20 iterations)."""
    noise_lr: float = 3.0e-4
    critic_lr: float = 1.0e-3
    gamma: float = 0.99
    """Per env step (a decision of ``n_exec`` steps is discounted by ``gamma ** n_exec``)."""
    lmbda: float = 0.95
    clip_epsilon: float = 0.05
    log_prob: str = "mean"
    """sum (the chain's exact log-density in the ratio) | mean (per dimension: the geometric mean
    of the density ratio over the chain's (K+1) H A dims, DPPO's conditioning; with sum one small
    step moves the ratio out of any clip range)."""
    target_kl: float | None = 0.002
    """Stop an iteration's epochs once their mean approximate KL (per chain dimension with
    log_prob=mean) exceeds this (null: never)."""
    max_grad_norm: float = 1.0
    kl_coeff: float = 0.0
    """Weight of the KL penalty to the imitation start (0: off)."""
    critic_warmup: int = 2
    """First iterations that train only the critic (the actor's first steps then follow a
    fitted baseline instead of a random one)."""
    train_perception: bool = False
    """Also fine-tune MoPA's perception (backbone and query banks); off: only the action head
    (and the encoding is computed once per sample without gradients)."""
    noise: str = "learned"
    """learned (ReinFlow's noise network) | fixed (sigma_init at every step)."""
    sigma_init: float = 0.1
    sigma_min: float = 0.02
    sigma_max: float = 0.3
    reward: str = "shaped"
    """sparse | dense (MiniHAB's normalized staged reward) | shaped (potential-based, the same
    optimum as sparse); see mopa_rl.rl.env."""
    success_bonus: float = 1.0
    max_steps: int = 200
    n_exec: int | None = None
    """Actions per decision (null: the policy's n_exec)."""
    workers: int | None = None
    """Collector worker processes (null: one per usable core, at most one per skill)."""
    workers_per_skill: int = 1
    collector: str = "sync"
    """single (this process) | sync (MultiSyncCollector) | ray (RayCollector)."""
    ray_address: str | None = None
    robot_mesh_keep: float | None = None
    eval_every: int = 5
    """Evaluate (validation seeds) every this many iterations, and after the last."""
    eval_runs: int = 1
    eval_episodes: int = 10
    eval_workers: int = 1
    seed: int = 0
    device: str = "cpu"
    threads: int | None = None
    """torch threads of the learner process (null: torch's default)."""
    progress: bool = True
    logger: str | None = "csv"
    """TorchRL logger backend for the per-iteration scalars, in OUT/logs (csv | tensorboard |
    wandb; null: none). Steps are environment steps."""
