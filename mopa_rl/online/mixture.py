"""The DAgger mixture policy: at each env step, the demonstrator's action with probability beta,
the learner's otherwise (Ross et al., 2011: pi_i = beta_i pi* + (1 - beta_i) pi_hat_i).

Every frame carries the same keys whoever acted. A chunk executor keeps its plan in the frame
(``"counter"``, ``("vla_action", "chunk")``, ``"observe_next"``), and a DAgger collector runs
across iterations, so one episode can start at beta = 1 (the learner never called) and finish at
beta < 1; TorchRL joins an episode's frames from several batches, which needs one key set. So
when the learner is not called, the mixture writes the executor's state as "no plan": the
counter at its replan interval (the next learner call plans from the current state), a zero
chunk and ``observe_next`` true (:func:`idle_executor_state`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.modules import MultiStepActorWrapper

from mopa_rl.keys import ACTION_KEY, OBSERVE_NEXT_KEY

__all__ = ["BY_DEMONSTRATOR_KEY", "DEMONSTRATOR_ACTION_KEY", "MixturePolicy", "idle_executor_state"]

#: Written by :class:`mopa_rl.envs.minihab.demonstrator_label.DemonstratorLabel`: the
#: demonstrator's action ``(B, A)``.
DEMONSTRATOR_ACTION_KEY: NestedKey = "demonstrator_action"
#: Which env steps executed the demonstrator's action, ``bool (B, 1)``.
BY_DEMONSTRATOR_KEY: NestedKey = "by_demonstrator"


class MixturePolicy(TensorDictModuleBase):
    """Executes ``demonstrator_action`` with probability ``beta`` per env and step, else the
    learner's.

    Args:
        learner: a module writing ``"action"`` (the MoPA chunk executor: 2 of 4 actions, replan).
        beta: initial mixing probability; a buffer, so :meth:`set_beta` on the learner side reaches
            collector workers with TorchRL's weight updates.
        seed: seeds the mixing coin flips (reproducible collection).

    With ``beta == 1`` the learner is not called at all (pure demonstrator rollouts cost no
    inference).
    """

    def __init__(self, learner: TensorDictModuleBase, beta: float = 1.0, seed: int = 0) -> None:
        super().__init__()
        self.learner = learner
        self.register_buffer("beta", torch.tensor(float(beta)))
        self.generator = torch.Generator().manual_seed(seed)
        self.in_keys = [*learner.in_keys, DEMONSTRATOR_ACTION_KEY]
        self.out_keys = [ACTION_KEY, BY_DEMONSTRATOR_KEY]

    def set_beta(self, beta: float) -> None:
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {beta}")
        self.beta.fill_(float(beta))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        demonstrator = tensordict.get(DEMONSTRATOR_ACTION_KEY, None)
        if demonstrator is None:
            raise KeyError(
                f"{DEMONSTRATOR_ACTION_KEY!r} missing: append "
                "mopa_rl.envs.minihab.demonstrator_label.DemonstratorLabel (or another labeller) "
                "to the env"
            )
        batch = demonstrator.shape[:-1]
        beta = float(self.beta)
        if beta >= 1.0:
            use_demonstrator = torch.ones((*batch, 1), dtype=torch.bool, device=demonstrator.device)
            if isinstance(self.learner, MultiStepActorWrapper):
                # The demonstrator drives: whatever the learner had planned is stale.
                for key, value in idle_executor_state(self.learner, demonstrator).items():
                    tensordict.set(key, value)
            return tensordict.set(ACTION_KEY, demonstrator.clone()).set(
                BY_DEMONSTRATOR_KEY, use_demonstrator
            )
        with torch.no_grad():
            tensordict = self.learner(tensordict)
        coin = torch.rand((*batch, 1), generator=self.generator).to(demonstrator.device)
        use_demonstrator = coin < beta
        action = torch.where(
            use_demonstrator, demonstrator, tensordict.get(ACTION_KEY).to(demonstrator.dtype)
        )
        return tensordict.set(ACTION_KEY, action).set(BY_DEMONSTRATOR_KEY, use_demonstrator)


def idle_executor_state(
    executor: MultiStepActorWrapper, action: torch.Tensor
) -> dict[NestedKey, torch.Tensor]:
    """The state a chunk executor keeps in each frame, set to "no plan": its next call plans.

    Args:
        executor: a :class:`~torchrl.modules.MultiStepActorWrapper` (e.g.
            :class:`mopa_rl.models.chunking.ChunkExecutor`) with ``n_steps`` set.
        action: an action of the batch ``(*B, A)`` (gives the batch, size, dtype and device).

    Returns:
        ``{counter_key: int32 (*B, 1) = the replan interval, cache key: zeros (*B, H, A)}`` and,
        for an executor that writes it, ``{"observe_next": True (*B, 1)}``.
    """
    if executor.n_steps is None:
        raise ValueError("idle_executor_state needs an executor with n_steps (the chunk length H)")
    batch = action.shape[:-1]
    interval = executor.replan_interval or executor.n_steps
    state: dict[NestedKey, torch.Tensor] = {
        executor.counter_key: torch.full(
            (*batch, 1), interval, dtype=torch.int32, device=action.device
        )
    }
    for cache_key in executor._actor_keys_map.values():
        state[cache_key] = action.new_zeros((*batch, executor.n_steps, action.shape[-1]))
    if OBSERVE_NEXT_KEY in executor.out_keys:
        state[OBSERVE_NEXT_KEY] = torch.ones((*batch, 1), dtype=torch.bool, device=action.device)
    return state
