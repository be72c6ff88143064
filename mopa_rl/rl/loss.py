"""``ClipPPOLoss`` for flow-policy chains, with an optional KL penalty to the imitation start.

The clipped surrogate, the critic loss and advantage normalization are TorchRL's own; this
subclass only fixes what a chain actor needs (no entropy bonus: the chain has no analytic
entropy and its noise is bounded; non-functional modules: a MoPA backbone is not copied into a
parameter tensordict) and adds ``loss_kl_ref``: ``kl_coeff * E[0.5 (log pi_theta(c) -
log pi_ref(c))^2]`` over the batch's chains ``c`` (the "k2" estimator of KL(pi_theta || pi_ref),
non-negative and finite where chain log-densities differ by many nats), with ``pi_ref`` a frozen
copy of the actor at the start of RL. It keeps the fine-tuned policy near the demonstrations'
behaviour, as a behaviour-cloning term would, without needing the demos.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.objectives import ClipPPOLoss

from .actor import FlowNoiseActor

__all__ = ["FlowPPOLoss"]


class FlowPPOLoss(ClipPPOLoss):
    """Clipped PPO on chain log-densities (+ optional KL to a reference actor).

    Args:
        actor: the :class:`~mopa_rl.rl.actor.FlowNoiseActor` being trained.
        critic: the value module (writes ``"state_value"``).
        reference: a frozen actor (the imitation start) for ``loss_kl_ref``; needed when
            ``kl_coeff > 0``.
        kl_coeff: weight of the KL penalty (0: off).
        **kwargs: ``ClipPPOLoss`` options (``clip_epsilon``, ``critic_coeff``,
            ``normalize_advantage``, ``loss_critic_type``, ...).
    """

    def __init__(
        self,
        actor: FlowNoiseActor,
        critic: Any,
        *,
        reference: FlowNoiseActor | None = None,
        kl_coeff: float = 0.0,
        **kwargs: Any,
    ) -> None:
        kwargs.setdefault("entropy_bonus", False)
        kwargs.setdefault("functional", False)
        super().__init__(actor, critic, **kwargs)
        if kl_coeff < 0:
            raise ValueError(f"kl_coeff must be >= 0, got {kl_coeff}")
        if kl_coeff > 0 and reference is None:
            raise ValueError("kl_coeff > 0 needs a reference actor (the imitation start)")
        self.kl_coeff = float(kl_coeff)
        # Held outside the module tree: not trained, not in the loss's state dict.
        self._reference = [reference.requires_grad_(False)] if reference is not None else []
        self._last_log_prob: torch.Tensor | None = None

    def _get_cur_log_prob(self, tensordict: TensorDictBase, params: Any = None):
        log_prob, dist, is_composite = super()._get_cur_log_prob(tensordict, params)
        if params is None:
            self._last_log_prob = log_prob  # the current policy's, reused by the KL term
        return log_prob, dist, is_composite

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = super().forward(tensordict)
        if self.kl_coeff > 0 and self._last_log_prob is not None:
            ref = self._reference[0]
            with torch.no_grad():
                chain = tensordict.get(self.tensor_keys.action)
                ref_log_prob = ref.get_dist(tensordict).log_prob(chain)
            log_ratio = self._last_log_prob - ref_log_prob
            out.set("loss_kl_ref", self.kl_coeff * 0.5 * log_ratio.square().mean())
            out.set("kl_ref", (0.5 * log_ratio.square().mean()).detach())
        self._last_log_prob = None
        return out
