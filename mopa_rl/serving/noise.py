"""Per-request flow noise: what makes a served policy's actions independent of batching.

A :class:`~mopa_rl.models.FlowPolicy` integrates its flow from Gaussian noise. In one process the
policy draws it from its own generator, seeded per episode (``policy.set_seed``). When many
workers share one policy copy behind a server, that generator cannot live with the policy: which
requests meet in a batch, and in which order, depends on timing. So each requester keeps the
generator (:class:`NoiseSource`, seeded with the episode seed as before) and sends its draws with
the request under :data:`NOISE_MAN_KEY` / :data:`NOISE_MOB_KEY`; the server integrates from the
noise it is given. The draws are the very numbers ``FlowPolicy.sample_noise`` would take from the
same generator, so a served episode replays the in-process one.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.utils import NestedKey

__all__ = ["NOISE_MAN_KEY", "NOISE_MOB_KEY", "NoiseShape", "NoiseSource"]

#: Unscaled standard-normal starting chunk of the manipulation branch, ``(B, H, d_man)`` float32.
NOISE_MAN_KEY: NestedKey = ("flow_noise", "man")
#: Unscaled standard-normal starting chunk of the mobility branch, ``(B, H, d_mob)`` float32.
NOISE_MOB_KEY: NestedKey = ("flow_noise", "mob")


@dataclass(frozen=True)
class NoiseShape:
    """The sizes a requester needs to draw a policy's noise: chunk ``H`` and the branch widths."""

    chunk_size: int
    d_man: int
    d_mob: int

    @classmethod
    def of(cls, policy: torch.nn.Module) -> NoiseShape:
        """From a :class:`~mopa_rl.models.FlowPolicy` (its chunk size and embodiment)."""
        return cls(policy.chunk_size, policy.embodiment.d_man, policy.embodiment.d_mob)


class NoiseSource:
    """A seeded generator drawing starting chunks in ``FlowPolicy.sample_noise``'s order.

    ``draw(b)`` returns ``(b, H, d_man)`` then ``(b, H, d_mob)`` standard-normal float32 tensors on
    the CPU: for the same seed, bit-identical to ``policy.sample_noise(b, generator)`` of a CPU
    policy with ``noise_scale = 1`` (the server applies the scale).
    """

    def __init__(self, shape: NoiseShape, seed: int | None = None) -> None:
        self.shape = shape
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        else:
            self.generator.seed()

    def seed(self, seed: int) -> None:
        """Restart the stream at ``seed`` (an episode's seed)."""
        self.generator.manual_seed(seed)

    def draw(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        h, g = self.shape.chunk_size, self.generator
        man = torch.randn(batch, h, self.shape.d_man, generator=g)
        mob = torch.randn(batch, h, self.shape.d_mob, generator=g)
        return man, mob
