"""Batched inference for simulation workers: one policy copy, many worker processes.

Evaluation (and any other loop of simulation workers) normally gives every worker process its own
policy copy. :func:`serve_policy` instead keeps one copy in this process (on the GPU when there is
one) behind TorchRL's :class:`~torchrl.modules.inference_server.InferenceServer`, which gathers
the requests that arrive together into one forward pass; the workers hold a
:class:`ServedPolicy` each, a picklable stand-in that :func:`mopa_rl.models.make_chunk_executor`
wraps like the policy itself. Every request carries noise drawn from the worker's episode-seeded
generator (:mod:`.noise`), so an episode's actions are the same served or in-process whatever the
batching, up to float rounding (about 1e-7; bit for bit with ``max_batch_size=1``: :mod:`.served`).

Usage::

    with serve_policy(policy, clients=2) as service:   # before the worker processes start
        ...  # hand service.handles[i] to worker i (spawned processes inherit its queues)
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import torch
from tensordict import TensorDictBase, lazy_stack
from tensordict.nn import TensorDictModuleBase
from torchrl.modules.inference_server import InferenceServer, MPTransport, PolicyClientModule

from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_KEY

from .noise import NOISE_MAN_KEY, NOISE_MOB_KEY, NoiseShape, NoiseSource
from .served import NoiseConditionedPolicy

__all__ = ["PolicyService", "ServedPolicy", "ServerOptions", "default_device", "serve_policy"]


@dataclass(frozen=True)
class ServerOptions:
    """How the inference server batches (``InferenceServer``'s arguments of the same names).

    Attributes:
        max_batch_size: most requests per forward pass (``None``: the number of clients).
        min_batch_size: requests to wait for (up to ``timeout``) before a pass; 1 dispatches
            whatever has arrived.
        timeout: seconds to wait for more work before dispatching a partial batch.
        device: the policy's device (``None``: ``cuda`` when available, else ``cpu``).
    """

    max_batch_size: int | None = None
    min_batch_size: int = 1
    timeout: float = 0.002
    device: str | None = None


def default_device() -> str:
    return "cuda" if torch.cuda.is_available() else "cpu"


class ServedPolicy(TensorDictModuleBase):
    """Worker-side stand-in for a FlowPolicy whose forward runs on an inference server.

    Looks like the policy to the chunk executor and the evaluation runner (``cfg.n_exec``,
    ``chunk_size``, ``cameras``, ``in_keys``, ``out_keys``, ``set_seed``, ``noise_scale``).
    ``forward(td)`` (batch ``[B]``) sends one request per row with the policy's input keys and the
    row's noise, and writes ``("vla_action", "chunk")`` ``(B, H, A)`` and ``"action"`` ``(B, A)``.
    """

    def __init__(self, client: Any, policy: torch.nn.Module) -> None:
        super().__init__()
        self.client = PolicyClientModule(client)
        self.in_keys = list(policy.in_keys)
        self.out_keys = [ACTION_CHUNK_KEY, ACTION_KEY]
        self.cameras = tuple(getattr(policy, "cameras", ()))
        self.cfg = SimpleNamespace(n_exec=policy.cfg.n_exec, chunk_size=policy.chunk_size)
        self.noise_scale = policy.noise_scale  # informational: the server applies its own
        self.noise_shape = NoiseShape.of(policy)
        self.noise: NoiseSource | None = None  # made in the worker: see __getstate__

    @property
    def chunk_size(self) -> int:
        return self.cfg.chunk_size

    def __getstate__(self) -> dict[str, Any]:
        # A generator pickles as a tensor, which multiprocessing shares by file descriptor; the
        # same descriptor twice in one spawn fails ("bad value(s) in fds_to_keep"). The worker
        # makes its own generator instead.
        return {**super().__getstate__(), "noise": None}

    def _source(self) -> NoiseSource:
        if self.noise is None:
            self.noise = NoiseSource(self.noise_shape)
        return self.noise

    def set_seed(self, seed: int) -> None:
        """Seed the noise of the coming requests (as ``FlowPolicy.set_seed`` does)."""
        self._source().seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        unbatched = tensordict.batch_dims == 0
        td = tensordict.unsqueeze(0) if unbatched else tensordict
        # The whole batch in one draw, as the policy itself does: the same numbers per row.
        man, mob = self._source().draw(td.batch_size[0])
        request = td.select(*self.in_keys).cpu()
        request.set(NOISE_MAN_KEY, man)
        request.set(NOISE_MOB_KEY, mob)
        futures = [self.client.submit(row) for row in request.unbind(0)]
        results = lazy_stack([f.result() for f in futures])
        chunk = results.get(ACTION_CHUNK_KEY).to(td.device or "cpu")
        if unbatched:
            chunk = chunk.squeeze(0)
        tensordict.set(ACTION_CHUNK_KEY, chunk)
        tensordict.set(ACTION_KEY, chunk[..., 0, :])
        return tensordict


@dataclass
class PolicyService:
    """What :func:`serve_policy` yields: one handle per worker, and the server's statistics."""

    handles: list[ServedPolicy]
    server: InferenceServer

    def stats(self) -> dict[str, float | int]:
        """TorchRL's server statistics: ``requests``, ``batches``, ``avg_batch_size``,
        ``p50_forward_ms``, ..."""
        return self.server.stats()


@contextmanager
def serve_policy(
    policy: torch.nn.Module,
    *,
    clients: int,
    options: ServerOptions | None = None,
    ctx: Any = None,
) -> Iterator[PolicyService]:
    """Serve ``policy`` from a thread of this process while the block runs.

    Args:
        policy: a :class:`~mopa_rl.models.FlowPolicy` (moved to ``options.device``, eval mode).
        clients: how many :class:`ServedPolicy` handles to make, one per worker (each has its own
            response queue; create the workers after this call so they inherit them).
        options: batching and device (:class:`ServerOptions`).
        ctx: the multiprocessing context of the workers (default ``spawn``).

    Yields:
        a :class:`PolicyService`: ``clients`` handles, picklable into spawned worker processes.
    """
    if clients < 1:
        raise ValueError(f"clients must be >= 1, got {clients}")
    opts = options or ServerOptions()
    device = opts.device or default_device()
    policy = policy.to(device).eval()
    transport = MPTransport(ctx or mp.get_context("spawn"))
    handles = [ServedPolicy(transport.client(), policy) for _ in range(clients)]
    server = InferenceServer(
        NoiseConditionedPolicy(policy),
        transport,
        max_batch_size=opts.max_batch_size or clients,
        min_batch_size=opts.min_batch_size,
        timeout=opts.timeout,
        policy_device=device,
        output_device="cpu",
    )
    with server:
        yield PolicyService(handles, server)
