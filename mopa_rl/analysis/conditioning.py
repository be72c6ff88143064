"""Does a policy read its instruction? The instruction-swap probe.

One language-conditioned MoPA serves every skill of a suite only if its actions depend on the
instruction where the observation alone does not say what to do (an open drawer in view: open it
further, or close it?). The probe takes demo frames, predicts each frame's chunk with its own
instruction and with every other skill's, from the same starting noise, and compares both with
the demonstrator's chunk of that frame. A policy that ignores the instruction predicts the same
chunk either way (``change`` 0, ``ratio`` 1); one that uses it moves its prediction
(``change`` > 0) and, where the skills disagree, away from the demonstrator's (``ratio`` > 1).

Errors are mean squared differences in the policy's normalized action units (every dimension on
the scale training sees), over the chunk steps that are not padding.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import NonTensorData, NonTensorStack, TensorDictBase

from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_IS_PAD_KEY, INSTRUCTION_KEY

__all__ = ["SwapRow", "instruction_swap", "swap_table"]


@dataclass(frozen=True)
class SwapRow:
    """Frames of ``skill`` (``own`` instruction) predicted with ``swapped`` instead.

    ``error_own`` / ``error_swapped``: mean squared error to the demonstrator's chunk with each
    instruction; ``change``: mean squared difference between the two predictions (all in
    normalized action units); ``ratio``: ``error_swapped / error_own``."""

    skill: str
    own: str
    swapped: str
    frames: int
    error_own: float
    error_swapped: float
    change: float

    @property
    def ratio(self) -> float:
        return self.error_swapped / self.error_own if self.error_own > 0 else float("inf")


def _with_instruction(td: TensorDictBase, text: str) -> TensorDictBase:
    out = td.clone(recurse=False)
    items = [NonTensorData(text) for _ in range(td.batch_size[0])]
    out.set(INSTRUCTION_KEY, NonTensorStack(*items, stack_dim=0))
    return out


def _per_frame(a: torch.Tensor, b: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean squared difference per frame over valid chunk steps and all dims ``(B,)``."""
    sq = (a - b).pow(2).mean(-1)  # (B, H)
    return (sq * valid).sum(-1) / valid.sum(-1).clamp(min=1)


@torch.no_grad()
def instruction_swap(
    policy: Any,
    batches: Iterable[tuple[TensorDictBase, list[dict[str, Any]]]],
    instructions: Sequence[str],
    *,
    seed: int = 0,
) -> list[SwapRow]:
    """The probe over demo frame ``batches`` (:func:`~.sources.demo_batches`: frames with their
    demonstrator chunk ``("vla_action", "chunk")`` ``(B, H, A)`` and padding, and where each
    comes from), swapping in each of ``instructions`` (the other skills'). Each batch's own and
    swapped predictions start from the same noise (seeded by ``seed`` and the batch number).

    Returns:
        one row per (skill, swapped instruction), skills in order of appearance.
    """
    sums: dict[tuple[str, str, str], list[float]] = {}
    order: dict[str, int] = {}
    norm = policy.action_normalizer.normalize
    for k, (td, info) in enumerate(batches):
        for where in info:
            order.setdefault(where["skill"], len(order))
        target = norm(td.get(ACTION_CHUNK_KEY).float())
        valid = (~td.get(ACTION_IS_PAD_KEY)).float()

        def predict(frames: TensorDictBase, k: int = k) -> torch.Tensor:
            gen = torch.Generator(device=policy.device).manual_seed(seed * 100_003 + k)
            return norm(policy.sample_chunk(frames, gen).cpu())

        own = predict(td)
        err_own = _per_frame(own, target, valid)
        for text in instructions:
            swapped = predict(_with_instruction(td, text))
            err_swap = _per_frame(swapped, target, valid)
            change = _per_frame(swapped, own, valid)
            for i, where in enumerate(info):
                if where["instruction"] == text:
                    continue
                acc = sums.setdefault((where["skill"], where["instruction"], text), [0, 0, 0, 0])
                acc[0] += 1
                acc[1] += float(err_own[i])
                acc[2] += float(err_swap[i])
                acc[3] += float(change[i])
    rows = [
        SwapRow(skill, own, text, int(n), e / n, s / n, c / n)
        for (skill, own, text), (n, e, s, c) in sums.items()
    ]
    return sorted(rows, key=lambda r: (order[r.skill], list(instructions).index(r.swapped)))


def swap_table(rows: Sequence[SwapRow]) -> str:
    """Markdown: one row per (skill, swapped instruction)."""
    lines = [
        "| skill | swapped to | frames | error, own instruction | error, swapped | ratio | change |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.skill} | {r.swapped} | {r.frames} | {r.error_own:.4f} | {r.error_swapped:.4f} "
            f"| {r.ratio:.2f} | {r.change:.4f} |"
        )
    return "\n".join(lines) + "\n"
