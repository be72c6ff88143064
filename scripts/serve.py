"""Serve a trained policy over a websocket: observation -> action chunk (docs/serving.md).

    python scripts/serve.py checkpoint=RUN_DIR                       # ws://127.0.0.1:8765
    python scripts/serve.py checkpoint=RUN_DIR host=0.0.0.0 port=9000 device=cuda

The request schema (cameras, image size, state size, action layout) comes from the checkpoint's
embodiment and is sent to every client on connect; ``mopa_rl.serving.network.PolicyClient`` is
the Python client. ``port=0`` picks a free port; the line ``[serve] listening on ws://...`` says
which. Stop with Ctrl-C.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from mopa_rl.checkpoints import load_trained_policy
from mopa_rl.serving import ServerOptions
from mopa_rl.serving.network import PolicyServer


@dataclass
class ServeConfig:
    checkpoint: str = MISSING
    """A run, checkpoint, last, best or policy folder."""
    host: str = "127.0.0.1"
    """Interface to listen on (0.0.0.0: every interface)."""
    port: int = 8765
    """0: a free port (printed)."""
    ema: bool = True
    """Use the EMA weights when the checkpoint has them."""
    noise_scale: float = 1.0
    """Scale of the flow's starting noise (0: the deterministic mean flow)."""
    seed: int = 0
    """Seeds the noise of requests that bring no seed of their own."""
    device: str | None = None
    """null: cuda when available, else cpu."""
    max_batch_size: int = 8
    """Requests from several connections batched into one forward pass, at most."""
    timeout: float = 0.002
    """Seconds the batcher waits for more requests before a partial batch."""


ConfigStore.instance().store(name="serve_schema", node=ServeConfig)


@hydra.main(version_base="1.3", config_path="../configs", config_name="serve")
def main(dcfg: Any) -> None:
    cfg: ServeConfig = OmegaConf.to_object(dcfg)
    options = ServerOptions(
        max_batch_size=cfg.max_batch_size, timeout=cfg.timeout, device=cfg.device
    )
    policy = load_trained_policy(cfg.checkpoint, ema=cfg.ema, device="cpu")
    policy.noise_scale = cfg.noise_scale
    server = PolicyServer(policy, cfg.host, cfg.port, options=options, seed=cfg.seed)
    meta = server.schema.metadata()
    print(
        f"[serve] cameras {meta['cameras']}, state {meta['state']['shape']}, "
        f"chunk {meta['action']['chunk_shape']}"
    )
    print(f"[serve] listening on {server.url}", flush=True)
    with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C ends serving quietly
        server.serve_forever()


if __name__ == "__main__":
    main()
