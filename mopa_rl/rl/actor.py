"""A flow policy's noisy chain as a TorchRL actor: sample with log-probability, ``get_dist``.

``ClipPPOLoss`` treats any module with ``get_dist`` as probabilistic: it calls
``actor.get_dist(td).log_prob(td[action])`` and compares with ``td[sample_log_prob]``. Here the
"action" is the chain (:data:`CHAIN_KEY`), its log-density is exact (:mod:`.chain`), and the env
receives the first ``n_exec`` actions of the chain's last element (:data:`EXEC_CHUNK_KEY`, in raw
units) through :class:`mopa_rl.rl.env.ChunkStep`.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_KEY, VLA_ACTION_KEY
from mopa_rl.models.flow_policy import FlowPolicy

from .chain import ChainNoise, sample_chain
from .distribution import LOG_PROB_REDUCTIONS, FlowChainDistribution, reduce_log_prob

__all__ = ["CHAIN_KEY", "COND_KEY", "EXEC_CHUNK_KEY", "LOG_PROB_KEY", "FlowNoiseActor"]

#: The sampled chain ``float32 (B, K + 1, H, A)`` in normalized action units.
CHAIN_KEY: NestedKey = ("flow", "chain")
#: Its log-density ``float32 (B,)`` at sampling time (the behaviour policy's).
LOG_PROB_KEY: NestedKey = ("flow", "log_prob")
#: The policy's conditioning of each decision (``policy.encode``), cached for the update when the
#: perception is frozen: the epochs then reuse it instead of re-running the backbone.
COND_KEY: NestedKey = ("flow", "cond")
#: The actions one decision executes ``float32 (B, n_exec, A)``, raw units.
EXEC_CHUNK_KEY: NestedKey = (VLA_ACTION_KEY, "executed")


class FlowNoiseActor(TensorDictModuleBase):
    """Acts with the noisy chain of ``policy``; ``get_dist`` for the PPO ratio.

    Reads ``policy.in_keys``; writes :data:`CHAIN_KEY`, :data:`LOG_PROB_KEY`,
    ``("vla_action", "chunk")`` ``(B, H, A)``, :data:`EXEC_CHUNK_KEY` ``(B, n_exec, A)`` and
    ``"action"`` (the first action), raw units.

    Args:
        policy: the flow policy (its velocity field is what RL fine-tunes).
        noise: the chain's per-step std (:class:`~mopa_rl.rl.chain.ChainNoise`).
        n_exec: actions executed per decision (``policy.cfg.n_exec`` by default).
        reduce: what :data:`LOG_PROB_KEY` and ``get_dist`` report: the chain's exact
            log-density (``"sum"``) or that per dimension (``"mean"``, see
            :class:`~mopa_rl.rl.distribution.FlowChainDistribution`).
    """

    #: Read by ``ClipPPOLoss`` to set its ``action`` / ``sample_log_prob`` keys.
    dist_sample_keys: ClassVar[list[NestedKey]] = [CHAIN_KEY]
    log_prob_keys: ClassVar[list[NestedKey]] = [LOG_PROB_KEY]

    def __init__(
        self,
        policy: FlowPolicy,
        noise: ChainNoise,
        n_exec: int | None = None,
        reduce: str = "sum",
    ) -> None:
        super().__init__()
        if reduce not in LOG_PROB_REDUCTIONS:
            raise ValueError(f"reduce must be one of {list(LOG_PROB_REDUCTIONS)}, got {reduce!r}")
        self.policy, self.noise, self.reduce = policy, noise, reduce
        self.n_exec = policy.cfg.n_exec if n_exec is None else n_exec
        if not 1 <= self.n_exec <= policy.chunk_size:
            raise ValueError(f"n_exec must be in [1, H={policy.chunk_size}], got {self.n_exec}")
        self.in_keys = list(policy.in_keys)
        self.out_keys = [CHAIN_KEY, LOG_PROB_KEY, ACTION_CHUNK_KEY, EXEC_CHUNK_KEY, ACTION_KEY]
        self.generator: torch.Generator | None = None

    def set_seed(self, seed: int) -> None:
        """Draw the chains' noise from a generator seeded with ``seed``."""
        self.generator = torch.Generator(device=self.policy.device).manual_seed(seed)

    def get_dist(self, tensordict: TensorDictBase) -> FlowChainDistribution:
        """The chain distribution at the observations of ``tensordict`` (any batch shape); the
        conditioning cached by :meth:`cache_encoding` when present."""
        flat = tensordict.reshape(-1)
        cond = flat.get(COND_KEY, None)
        if cond is None:
            cond = self.policy.encode(flat)
        return FlowChainDistribution(
            self.policy, self.noise, cond, tensordict.batch_size, self.reduce
        )

    @torch.no_grad()
    def cache_encoding(self, data: TensorDictBase, chunk: int = 256) -> TensorDictBase:
        """Write :data:`COND_KEY` (``policy.encode`` of every decision, no gradients) into
        ``data``, ``chunk`` decisions at a time. Only valid while the encoder is not trained."""
        flat = data.reshape(-1)
        parts = [self.policy.encode(flat[i : i + chunk]) for i in range(0, flat.shape[0], chunk)]
        cond = torch.cat(parts, dim=0) if len(parts) > 1 else parts[0]
        return data.set(COND_KEY, cond.reshape(data.shape))

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Sample one decision per observation (batch ``[]`` or ``[B]``)."""
        work = tensordict.reshape(-1)
        cond = self.policy.encode(work)
        chain, log_prob = sample_chain(self.policy, self.noise, cond, self.generator)
        log_prob = reduce_log_prob(log_prob, chain[0].numel(), self.reduce)
        chunk = self.policy.action_normalizer.unnormalize(chain[:, -1])
        shape = tensordict.batch_size
        tensordict.set(CHAIN_KEY, chain.reshape(*shape, *chain.shape[1:]))
        tensordict.set(LOG_PROB_KEY, log_prob.reshape(shape))
        tensordict.set(ACTION_CHUNK_KEY, chunk.reshape(*shape, *chunk.shape[1:]))
        executed = chunk[:, : self.n_exec]
        tensordict.set(EXEC_CHUNK_KEY, executed.reshape(*shape, *executed.shape[1:]))
        tensordict.set(ACTION_KEY, chunk[:, 0].reshape(*shape, chunk.shape[-1]))
        return tensordict
