"""The critic: an MLP on the normalized state and, in a multi-skill suite, the skill.

The state alone does not say which skill an episode plays (OpenDrawer and CloseDrawer start from
alike states), so with ``instructions`` the critic also reads ``"language_instruction"`` and adds a
learned embedding of it. It normalizes the state with a frozen copy of the policy's state
normalizer (the demos' statistics), so its inputs are on the scale the policy sees.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from mopa_rl.keys import INSTRUCTION_KEY, STATE_KEY
from mopa_rl.normalization import Normalizer

__all__ = ["VALUE_KEY", "StateValue"]

#: TorchRL's default ``state_value`` key (GAE and ``ClipPPOLoss`` read it).
VALUE_KEY = "state_value"


class StateValue(TensorDictModuleBase):
    """``V(s, skill)``: reads ``("observation", "state")`` ``(B, d_s)`` (and the instruction);
    writes ``"state_value"`` ``(B, 1)``.

    Args:
        state_normalizer: the policy's (copied, frozen).
        instructions: one per skill (empty: the state only).
        width, depth: the MLP's size.
    """

    def __init__(
        self,
        state_normalizer: Normalizer,
        instructions: Sequence[str] = (),
        width: int = 256,
        depth: int = 2,
    ) -> None:
        super().__init__()
        self.normalizer = copy.deepcopy(state_normalizer).requires_grad_(False)
        self.instructions = list(instructions)
        d_s = int(self.normalizer.shift.shape[0])
        self.skill = nn.Embedding(len(self.instructions), width) if self.instructions else None
        layers: list[nn.Module] = [nn.Linear(d_s, width)]
        for _ in range(depth - 1):
            layers += [nn.SiLU(), nn.Linear(width, width)]
        self.trunk = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.SiLU(), nn.Linear(width, 1))
        self.in_keys = [STATE_KEY, INSTRUCTION_KEY] if self.instructions else [STATE_KEY]
        self.out_keys = [VALUE_KEY]

    def _skill_index(self, td: TensorDictBase, batch: int) -> torch.Tensor:
        value = td.get(INSTRUCTION_KEY, None)
        if value is None:
            raise KeyError(f"the critic reads {INSTRUCTION_KEY!r} (one string per sample)")
        items = value.tolist() if hasattr(value, "tolist") else value
        items = [items] * batch if isinstance(items, str) else list(items)
        try:
            idx = [self.instructions.index(s) for s in items]
        except ValueError as err:
            raise ValueError(
                f"{INSTRUCTION_KEY!r}: {err}; the critic knows {self.instructions}"
            ) from None
        return torch.tensor(idx, device=self.normalizer.shift.device)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        flat = tensordict.reshape(-1)
        state = flat.get(STATE_KEY).to(self.normalizer.shift.device, torch.float32)
        h = self.trunk(self.normalizer(state))
        if self.skill is not None:
            h = h + self.skill(self._skill_index(flat, state.shape[0]))
        value = self.head(h)
        return tensordict.set(VALUE_KEY, value.reshape(*tensordict.batch_size, 1))
