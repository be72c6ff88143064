"""The chain distribution ``ClipPPOLoss`` asks the actor for (``get_dist``)."""

from __future__ import annotations

from typing import ClassVar

import torch
from tensordict import TensorDictBase
from torch.distributions import Distribution

from mopa_rl.models.flow_policy import FlowPolicy

from .chain import ChainNoise, chain_log_prob, sample_chain

__all__ = ["LOG_PROB_REDUCTIONS", "FlowChainDistribution", "reduce_log_prob"]

LOG_PROB_REDUCTIONS = ("sum", "mean")


def reduce_log_prob(log_prob: torch.Tensor, size: int, reduce: str) -> torch.Tensor:
    """The chain log-density ``(B,)`` as PPO uses it: itself (``"sum"``) or per dimension."""
    return log_prob if reduce == "sum" else log_prob / size


class FlowChainDistribution(Distribution):
    """The density of noisy denoising chains ``(K + 1, H, A)`` given one conditioning per sample.

    Holds the policy, the noise module and the conditioning (computed with gradients by the
    actor's ``get_dist``), so :meth:`log_prob` is differentiable in every weight that shapes a
    chain. No analytic entropy (the marginal of the chunk has none); PPO here runs without an
    entropy bonus, the bounded noise keeps exploring.

    Args:
        policy: the flow policy.
        noise: the chain's per-step std.
        cond: ``policy.encode(td)`` of batch ``[N]``.
        batch_shape: the shape :meth:`log_prob` returns (the caller's batch, ``N`` elements).
        reduce: ``"sum"``: the chain's exact log-density; ``"mean"``: that divided by the chain's
            size ``(K + 1) H A``, so that PPO's ratio is the per-dimension geometric mean of the
            chain's density ratio (DPPO's conditioning: over a few hundred dimensions the exact
            ratio leaves any clip range after one small step).
    """

    arg_constraints: ClassVar[dict] = {}
    has_rsample = False

    def __init__(
        self,
        policy: FlowPolicy,
        noise: ChainNoise,
        cond: TensorDictBase,
        batch_shape: torch.Size,
        reduce: str = "sum",
    ) -> None:
        if reduce not in LOG_PROB_REDUCTIONS:
            raise ValueError(f"reduce must be one of {list(LOG_PROB_REDUCTIONS)}, got {reduce!r}")
        self.policy, self.noise, self.cond, self.reduce = policy, noise, cond, reduce
        k = policy.cfg.num_inference_steps
        event = torch.Size((k + 1, policy.chunk_size, policy.embodiment.action_dim))
        super().__init__(torch.Size(batch_shape), event, validate_args=False)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        """``log p(chain)`` of ``value (*batch_shape, K + 1, H, A)`` -> ``batch_shape``."""
        flat = value.reshape(-1, *self.event_shape)
        log_prob = chain_log_prob(self.policy, self.noise, self.cond, flat)
        return reduce_log_prob(log_prob, self.event_shape.numel(), self.reduce).reshape(
            self.batch_shape
        )

    @torch.no_grad()
    def sample(self, sample_shape: tuple[int, ...] = ()) -> torch.Tensor:
        """Fresh chains ``(*sample_shape, *batch_shape, K + 1, H, A)``."""
        n = int(torch.Size(sample_shape).numel())
        cond = self.cond if n == 1 else self.cond.expand(n, *self.cond.batch_size).reshape(-1)
        chain, _ = sample_chain(self.policy, self.noise, cond)
        return chain.reshape(*sample_shape, *self.batch_shape, *self.event_shape)
