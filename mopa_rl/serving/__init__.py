"""Serving a trained policy: batched inference for simulation workers (:mod:`.batched`, on
TorchRL's inference server) and a network policy server with its client (:mod:`.network`).

:mod:`.network` imports ``websockets`` and ``msgpack`` (the ``serve`` extra): import it directly.
"""

from .batched import PolicyService, ServedPolicy, ServerOptions, default_device, serve_policy
from .noise import NOISE_MAN_KEY, NOISE_MOB_KEY, NoiseShape, NoiseSource
from .served import NoiseConditionedPolicy

__all__ = [
    "NOISE_MAN_KEY",
    "NOISE_MOB_KEY",
    "NoiseConditionedPolicy",
    "NoiseShape",
    "NoiseSource",
    "PolicyService",
    "ServedPolicy",
    "ServerOptions",
    "default_device",
    "serve_policy",
]
