"""Fixtures for the loss tests: the demo buffer's batch layout, a tiny policy."""

from __future__ import annotations

import pytest
import torch
from tensordict import NonTensorStack, TensorDict

from mopa_rl.models import MoPAPolicy, PolicyConfig, make_policy


def make_batch(batch: int = 3, seed: int = 0) -> TensorDict:
    """Random content with the keys the demo buffer writes (64x64 images for speed)."""
    g = torch.Generator().manual_seed(seed)
    images = {
        cam: torch.randint(0, 256, (batch, 3, 64, 64), dtype=torch.uint8, generator=g)
        for cam in ("fetch_head", "fetch_hand")
    }
    return TensorDict(
        {
            "observation": {"image": images, "state": torch.randn(batch, 42, generator=g)},
            "language_instruction": NonTensorStack(
                *(["pick the apple", "open the drawer"] * batch)[:batch]
            ),
            "vla_action": {"chunk": torch.randn(batch, 4, 11, generator=g)},
            "action_is_pad": torch.zeros(batch, 4, dtype=torch.bool),
        },
        batch_size=[batch],
    )


@pytest.fixture
def batch_factory():
    return make_batch


@pytest.fixture
def policy() -> MoPAPolicy:
    torch.manual_seed(0)
    return make_policy(PolicyConfig(image_size=[64, 64])).eval()
