"""A network policy server for a robot or another process: observation -> action chunk.

:class:`PolicyServer` answers websocket requests (msgpack messages, :mod:`.wire`; the schema is
:mod:`.schema`, documented in docs/serving.md) with one policy copy behind TorchRL's
:class:`~torchrl.modules.inference_server.InferenceServer`, so requests that arrive together from
several connections share a forward pass. A bad request gets an error reply naming the key and
what was expected, and the connection stays open. :class:`PolicyClient` is the matching client.

A request's ``seed`` seeds the flow's starting noise of that request alone: the same observation
and seed give the same chunk as ``policy.set_seed(seed); policy(td)`` in process. Without a seed
the noise comes from the server's own generator (seeded once at start-up).
"""

from __future__ import annotations

import threading
from contextlib import ExitStack
from typing import Any

import numpy as np
import torch
from torchrl.modules.inference_server import InferenceServer, ThreadingTransport
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect
from websockets.sync.server import Server, ServerConnection, serve

from mopa_rl.keys import ACTION_CHUNK_KEY

from .batched import ServerOptions, default_device
from .noise import NOISE_MAN_KEY, NOISE_MOB_KEY, NoiseShape, NoiseSource
from .schema import RequestError, RequestSchema
from .served import NoiseConditionedPolicy
from .wire import WireError, pack, unpack

__all__ = ["PolicyClient", "PolicyServer", "PolicyServerError"]

#: Largest message accepted (three 256x256 cameras are 0.6 MB).
MAX_MESSAGE_BYTES = 1 << 24


class PolicyServer:
    """Serve ``policy`` on ``ws://host:port`` (``port=0``: a free port, see :attr:`port`).

    Args:
        policy: a :class:`~mopa_rl.models.FlowPolicy` (moved to ``options.device``, eval mode).
        host, port: where to listen.
        options: batching and device (:class:`~mopa_rl.serving.ServerOptions`; its
            ``max_batch_size`` defaults to 8 here).
        seed: seeds the noise of requests that bring no seed.
    """

    def __init__(
        self,
        policy: torch.nn.Module,
        host: str = "127.0.0.1",
        port: int = 8765,
        *,
        options: ServerOptions | None = None,
        seed: int = 0,
    ) -> None:
        opts = options or ServerOptions()
        device = opts.device or default_device()
        policy = policy.to(device).eval()
        self.schema = RequestSchema.from_policy(policy)
        self._shape = NoiseShape.of(policy)
        self._noise = NoiseSource(self._shape, seed)
        self._noise_lock = threading.Lock()
        transport = ThreadingTransport()
        self._inference = InferenceServer(
            NoiseConditionedPolicy(policy),
            transport,
            max_batch_size=opts.max_batch_size or 8,
            min_batch_size=opts.min_batch_size,
            timeout=opts.timeout,
            policy_device=device,
            output_device="cpu",
        )
        self._client = self._inference.client()
        self._ws: Server = serve(self._handle, host, port, max_size=MAX_MESSAGE_BYTES)
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return self._ws.socket.getsockname()[1]

    @property
    def url(self) -> str:
        host = self._ws.socket.getsockname()[0]
        return f"ws://{host}:{self.port}"

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> PolicyServer:
        """Serve from a background thread (tests, notebooks); :meth:`serve_forever` blocks."""
        self._inference.start()
        self._thread = threading.Thread(target=self._ws.serve_forever, daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self._inference.start()
        try:
            self._ws.serve_forever()
        finally:
            self._inference.shutdown()

    def shutdown(self) -> None:
        self._ws.shutdown()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._inference.shutdown()

    def __enter__(self) -> PolicyServer:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.shutdown()

    # -- requests -------------------------------------------------------------------------------
    def _handle(self, ws: ServerConnection) -> None:
        ws.send(pack(self.schema.metadata()))
        try:
            for message in ws:
                ws.send(pack(self.reply(message)))
        except ConnectionClosed:
            pass

    def reply(self, message: bytes | str) -> dict[str, Any]:
        """The reply to one raw message: an action chunk, the metadata, or an error."""
        request_id = None
        try:
            request = unpack(message)
            if isinstance(request, dict):
                request_id = request.get("id")
            kind = request.get("type", "infer") if isinstance(request, dict) else None
            if kind == "metadata":
                return self.schema.metadata()
            if kind != "infer":
                raise RequestError("type", f"expected 'infer' or 'metadata', got {kind!r}")
            td, seed = self.schema.parse(request)
            chunk = self._infer(td, seed)
        except (RequestError, WireError) as err:
            return _error(request_id, getattr(err, "key", "message"), str(err))
        except Exception as err:  # the server must keep serving: report it and go on
            return _error(request_id, None, f"{type(err).__name__}: {err}")
        return {"type": "action", "id": request_id, "chunk": chunk, "action": chunk[0]}

    def _infer(self, td: Any, seed: int | None) -> np.ndarray:
        if seed is None:
            with self._noise_lock:
                man, mob = self._noise.draw(1)
        else:
            man, mob = NoiseSource(self._shape, seed).draw(1)
        td.set(NOISE_MAN_KEY, man[0])
        td.set(NOISE_MOB_KEY, mob[0])
        out = self._client(td)
        return out.get(ACTION_CHUNK_KEY).numpy().astype(np.float32)


def _error(request_id: Any, key: str | None, message: str) -> dict[str, Any]:
    return {"type": "error", "id": request_id, "key": key, "error": message}


class PolicyServerError(RuntimeError):
    """An error reply from the server; ``key`` names the offending request entry (or None)."""

    def __init__(self, key: str | None, message: str) -> None:
        super().__init__(message)
        self.key = key


class PolicyClient:
    """A blocking client of :class:`PolicyServer`.

    ``metadata`` holds the server's schema (the handshake). ``infer(images, state, instruction,
    seed)`` sends one observation (``images``: ``{camera: uint8 (H, W, 3)}``, ``state``:
    ``(d_s,)`` float) and returns ``{"chunk": float32 (H, A), "action": (A,)}``.

    Raises (``infer``):
        PolicyServerError: the server rejected the request (the message says why).
    """

    def __init__(self, url: str, timeout: float = 30.0) -> None:
        # connect() as a context manager: websockets 17 deprecates holding a bare connection.
        self._stack = ExitStack()
        self._ws = self._stack.enter_context(
            connect(url, max_size=MAX_MESSAGE_BYTES, open_timeout=timeout)
        )
        self._timeout = timeout
        try:
            self.metadata: dict[str, Any] = unpack(self._ws.recv(timeout=timeout))
        except BaseException:
            self._stack.close()
            raise

    def infer(
        self,
        images: dict[str, np.ndarray] | None,
        state: np.ndarray,
        instruction: str | None = None,
        seed: int | None = None,
    ) -> dict[str, np.ndarray]:
        request: dict[str, Any] = {"type": "infer", "images": images or {}, "state": state}
        if instruction is not None:
            request["instruction"] = instruction
        if seed is not None:
            request["seed"] = seed
        return self.send(request)

    def send(self, request: dict[str, Any]) -> dict[str, Any]:
        """Send a raw request map; return the reply (raises on an error reply)."""
        self._ws.send(pack(request))
        reply = unpack(self._ws.recv(timeout=self._timeout))
        if reply.get("type") == "error":
            raise PolicyServerError(reply.get("key"), reply.get("error", "unknown error"))
        return reply

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
