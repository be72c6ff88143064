"""Chunk execution: run the first ``n_exec`` actions of each chunk, then replan.

TorchRL's :class:`~torchrl.modules.MultiStepActorWrapper` does exactly this (receding horizon
through ``replan_interval``): it calls the policy when ``"is_init"`` is set or when ``n_exec``
actions of the cached chunk have been used, and otherwise writes the next cached action to
``"action"`` without touching the policy. The env must carry an
:class:`~torchrl.envs.transforms.InitTracker` (``"is_init"``).

:class:`ChunkExecutor` also writes ``"observe_next"`` (:data:`mopa_rl.keys.OBSERVE_NEXT_KEY`):
whether it will read the observation the coming env step returns, i.e. whether it replans next.
An env made with ``render_on_demand=True`` renders its cameras only then.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.modules import MultiStepActorWrapper

from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_KEY, OBSERVE_NEXT_KEY
from mopa_rl.models.flow_policy import FlowPolicy

__all__ = ["ChunkExecutor", "make_chunk_executor"]


class ChunkExecutor(MultiStepActorWrapper):
    """TorchRL's receding-horizon wrapper, telling the env which observations it will read."""

    @property
    def out_keys(self) -> list:
        return [*super().out_keys, OBSERVE_NEXT_KEY]

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        out = super().forward(tensordict, *args, **kwargs)
        # The counter holds the actions used from the current chunk; at replan_interval the next
        # call replans, so it reads the next observation (a reset renders regardless).
        used = out.get(self.counter_key)
        return out.set(OBSERVE_NEXT_KEY, used >= self.replan_interval)


def make_chunk_executor(policy: FlowPolicy, n_exec: int | None = None) -> ChunkExecutor:
    """Wrap ``policy`` so each env step consumes one action of its current chunk.

    Args:
        policy: the policy (writes ``("vla_action", "chunk")`` ``(B, H, A)``).
        n_exec: actions executed per chunk; ``policy.cfg.n_exec`` (2 of H = 4) by default.
    """
    n_exec = policy.cfg.n_exec if n_exec is None else n_exec
    if not 1 <= n_exec <= policy.chunk_size:
        raise ValueError(f"n_exec must be in [1, H={policy.chunk_size}], got {n_exec}")
    return ChunkExecutor(
        policy,
        n_steps=policy.chunk_size,
        chunk_keys=[ACTION_CHUNK_KEY],
        action_keys=[ACTION_KEY],
        replan_interval=n_exec,
    )
