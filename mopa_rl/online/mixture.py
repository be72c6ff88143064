"""The DAgger mixture policy: at each env step, the demonstrator's action with probability beta,
the learner's otherwise (Ross et al., 2011: pi_i = beta_i pi* + (1 - beta_i) pi_hat_i)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from mopa_rl.keys import ACTION_KEY

__all__ = ["BY_DEMONSTRATOR_KEY", "DEMONSTRATOR_ACTION_KEY", "MixturePolicy"]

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
            return tensordict.set(ACTION_KEY, demonstrator.clone()).set(
                BY_DEMONSTRATOR_KEY, use_demonstrator
            )
        counter_key = getattr(self.learner, "counter_key", None)
        if counter_key is not None and tensordict.get(counter_key, None) is None:
            # The learner has not acted in these episodes yet (beta was 1 until now): a chunk
            # executor then plans from the current state, as after a reset.
            init_key = self.learner.init_key
            tensordict.set(init_key, torch.ones_like(tensordict.get(init_key)))
        with torch.no_grad():
            tensordict = self.learner(tensordict)
        coin = torch.rand((*batch, 1), generator=self.generator).to(demonstrator.device)
        use_demonstrator = coin < beta
        action = torch.where(
            use_demonstrator, demonstrator, tensordict.get(ACTION_KEY).to(demonstrator.dtype)
        )
        return tensordict.set(ACTION_KEY, action).set(BY_DEMONSTRATOR_KEY, use_demonstrator)
