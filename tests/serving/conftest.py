"""A tiny MoPA policy on 64x64 images and observations with the env's keys (random content)."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch
from tensordict import NonTensorStack, TensorDict

from mopa_rl.models import MoPAPolicy, PolicyConfig, make_policy

IMAGE = 64
INSTRUCTIONS = ("pick the apple", "open the fridge door and hold it", "place the bowl")


def observation(batch: int, seed: int, instructions: tuple[str, ...] = INSTRUCTIONS) -> TensorDict:
    """``[batch]`` observations: two cameras ``(3, 64, 64)`` uint8, a 42-D state, instructions."""
    g = torch.Generator().manual_seed(seed)
    cams = {
        cam: torch.randint(0, 256, (batch, 3, IMAGE, IMAGE), dtype=torch.uint8, generator=g)
        for cam in ("fetch_head", "fetch_hand")
    }
    text = NonTensorStack(*[instructions[i % len(instructions)] for i in range(batch)])
    return TensorDict(
        {"observation": {"image": cams, "state": torch.randn(batch, 42, generator=g)},
         "language_instruction": text},
        batch_size=[batch],
    )  # fmt: skip


@pytest.fixture
def obs() -> Callable[..., TensorDict]:
    """:func:`observation`, as a fixture (tests import no conftest module)."""
    return observation


@pytest.fixture(scope="module")
def policy() -> MoPAPolicy:
    torch.manual_seed(0)
    return make_policy(PolicyConfig(image_size=[IMAGE, IMAGE])).eval()
