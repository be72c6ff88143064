"""One PPO update: GAE advantages, then epochs of shuffled minibatches of the clipped loss.

The pieces are TorchRL's (``GAE``, ``ClipPPOLoss`` through :class:`~mopa_rl.rl.loss.FlowPPOLoss`);
this module is the loop around them that the RL run and the tests share.
"""

from __future__ import annotations

from collections import defaultdict

import torch
from tensordict import TensorDictBase
from torchrl.objectives.value import GAE

__all__ = ["compute_advantage", "make_gae", "ppo_update"]


def make_gae(critic: torch.nn.Module, gamma: float, lmbda: float) -> GAE:
    """TorchRL's GAE at the decision level (``gamma`` there is ``gamma_step ** n_exec``).

    ``deactivate_vmap``: the critic reads the instruction strings, which ``vmap`` cannot batch.
    """
    return GAE(gamma=gamma, lmbda=lmbda, value_network=critic, deactivate_vmap=True)


@torch.no_grad()
def compute_advantage(data: TensorDictBase, gae: GAE) -> TensorDictBase:
    """Write ``"advantage"`` and ``"value_target"`` into ``data`` (time is its last batch dim)."""
    return gae(data)


def ppo_update(
    data: TensorDictBase,
    loss_module: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    *,
    epochs: int,
    minibatch_size: int,
    max_grad_norm: float = 1.0,
    target_kl: float | None = None,
    critic_only: bool = False,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """Optimize ``loss_module`` on ``data`` (with advantages) for ``epochs`` passes.

    Args:
        data: decisions with ``"advantage"`` / ``"value_target"``, any batch shape.
        loss_module: a ``ClipPPOLoss`` (its ``loss_*`` outputs are summed).
        optimizer: over the actor's and the critic's trainable parameters.
        epochs, minibatch_size: passes over the data and decisions per step.
        max_grad_norm: gradient clipping.
        target_kl: stop after the epoch whose mean approximate KL to the behaviour policy
            exceeded this (None: run every epoch).
        critic_only: train the critic alone (a warm-up before the actor moves).
        generator: the minibatches' shuffling.

    Returns:
        means over the steps of every logged scalar, plus ``"updates"`` and ``"epochs"`` run.
    """
    if epochs < 1 or minibatch_size < 1:
        raise ValueError(f"epochs and minibatch_size must be >= 1, got {epochs}, {minibatch_size}")
    flat = data.reshape(-1)
    n = flat.shape[0]
    params = [p for group in optimizer.param_groups for p in group["params"]]
    sums: dict[str, float] = defaultdict(float)
    updates = ran = 0
    for _ in range(epochs):
        epoch_kl, steps = 0.0, 0
        for idx in torch.randperm(n, generator=generator).split(minibatch_size):
            out = loss_module(flat[idx])
            if critic_only:
                loss = out["loss_critic"]
            else:
                loss = sum(v for k, v in out.items() if k.startswith("loss_"))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
            optimizer.step()
            for key, value in out.items():
                if value.numel() == 1:
                    sums[key] += float(value.detach())
            sums["grad_norm"] += float(grad_norm)
            epoch_kl += float(out["kl_approx"])
            steps += 1
        updates += steps
        ran += 1
        if target_kl is not None and not critic_only and epoch_kl / steps > target_kl:
            break
    stats = {k: v / max(updates, 1) for k, v in sums.items()}
    return {**stats, "updates": float(updates), "epochs": float(ran)}
