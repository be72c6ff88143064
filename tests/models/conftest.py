"""Shared fixtures: a tiny policy on 64x64 images (4 vision tokens per camera) and batches."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch
from tensordict import NonTensorStack, TensorDict

from mopa_rl.models import MoPAPolicy, PolicyConfig, make_policy

IMAGE = 64
INSTRUCTIONS = ("pick the apple", "open the fridge door and hold it", "place the bowl")


def tiny_config(**overrides) -> PolicyConfig:
    """The tiny preset on small images; keyword overrides go to PolicyConfig."""
    return PolicyConfig(image_size=[IMAGE, IMAGE], **overrides)


def make_batch(
    batch: int = 3, *, seed: int = 0, chunk: bool = True, image: int = IMAGE, state_dim: int = 42
) -> TensorDict:
    """A TensorDict with the demo buffer's keys (random content)."""
    g = torch.Generator().manual_seed(seed)
    cams = {
        cam: torch.randint(0, 256, (batch, 3, image, image), dtype=torch.uint8, generator=g)
        for cam in ("fetch_head", "fetch_hand")
    }
    data = {
        "observation": {"image": cams, "state": torch.randn(batch, state_dim, generator=g)},
        "language_instruction": NonTensorStack(
            *[INSTRUCTIONS[i % len(INSTRUCTIONS)] for i in range(batch)]
        ),
    }
    if chunk:
        data["vla_action"] = {"chunk": torch.randn(batch, 4, 11, generator=g)}
        data["action_is_pad"] = torch.zeros(batch, 4, dtype=torch.bool)
    return TensorDict(data, batch_size=[batch])


@pytest.fixture
def batch_factory() -> Callable[..., TensorDict]:
    return make_batch


@pytest.fixture
def config_factory() -> Callable[..., PolicyConfig]:
    return tiny_config


@pytest.fixture
def policy() -> MoPAPolicy:
    torch.manual_seed(0)
    return make_policy(tiny_config())
