"""What a network request must hold, read from the served checkpoint (docs/serving.md).

The cameras, the image size, the state size and the action layout all come from the policy and its
embodiment, so a three-camera 17-D robot needs no new code here. :meth:`RequestSchema.metadata` is
the handshake message that tells a client the schema; :meth:`RequestSchema.parse` checks a request
against it and names the key and what was expected when it does not fit.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import NonTensorData, TensorDict

from mopa_rl.keys import INSTRUCTION_KEY, STATE_KEY, image_key

__all__ = ["PROTOCOL_VERSION", "RequestError", "RequestSchema"]

#: Bumped when a message's layout changes incompatibly.
PROTOCOL_VERSION = 1
_STATE_DTYPES = ("float32", "float64")
_REQUEST_KEYS = ("type", "id", "images", "state", "instruction", "seed")


class RequestError(ValueError):
    """A request that does not fit the schema; ``key`` names the offending entry."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key


@dataclass(frozen=True)
class RequestSchema:
    """The request layout of one policy.

    Attributes:
        cameras: camera names, each an ``(H, W, 3)`` uint8 RGB image.
        image_hw: ``(H, W)`` of every camera (``None`` when the policy reads no camera).
        state_dim: length of the state vector (float32 or float64).
        reads_instruction: whether the instruction text is required.
        embodiment: the embodiment's fields (``Embodiment.to_dict``): action names and branches.
        chunk_size: actions per reply chunk ``H``; ``n_exec``: how many to execute before asking
            again (the policy's training setting).
    """

    cameras: tuple[str, ...]
    image_hw: tuple[int, int] | None
    state_dim: int
    reads_instruction: bool
    embodiment: dict[str, Any]
    chunk_size: int
    n_exec: int

    @classmethod
    def from_policy(cls, policy: torch.nn.Module) -> RequestSchema:
        cameras = tuple(getattr(policy, "cameras", ()))
        return cls(
            cameras=cameras,
            image_hw=tuple(policy.cfg.image_size) if cameras else None,
            state_dim=policy.cfg.state_dim,
            reads_instruction=INSTRUCTION_KEY in policy.in_keys,
            embodiment=policy.embodiment.to_dict(),
            chunk_size=policy.chunk_size,
            n_exec=policy.cfg.n_exec,
        )

    @property
    def action_dim(self) -> int:
        return len(self.embodiment["action_names"])

    def metadata(self) -> dict[str, Any]:
        """The handshake message (sent on connect and on ``{"type": "metadata"}``)."""
        h, w = self.image_hw or (0, 0)
        return {
            "type": "metadata",
            "protocol_version": PROTOCOL_VERSION,
            "cameras": {c: {"shape": [h, w, 3], "dtype": "uint8"} for c in self.cameras},
            "state": {"shape": [self.state_dim], "dtype": list(_STATE_DTYPES)},
            "instruction": "str" if self.reads_instruction else "optional str (not read)",
            "seed": "optional int >= 0 (noise seed: the same seed gives the same chunk)",
            "action": {
                "chunk_shape": [self.chunk_size, self.action_dim],
                "dtype": "float32",
                "names": list(self.embodiment["action_names"]),
                "n_exec": self.n_exec,
            },
            "embodiment": self.embodiment,
        }

    # -- checking a request ---------------------------------------------------------------------
    def parse(self, request: Any) -> tuple[TensorDict, int | None]:
        """A request map -> (unbatched policy input TensorDict, noise seed or None).

        Raises:
            RequestError: an unknown key, a missing or extra camera, a wrong dtype or shape, a
                non-finite value, a missing instruction or a bad seed.
        """
        if not isinstance(request, Mapping):
            raise RequestError("request", f"expected a map, got {type(request).__name__}")
        unknown = sorted(str(k) for k in request if k not in _REQUEST_KEYS)
        if unknown:
            raise RequestError(
                unknown[0], f"unknown key(s) {unknown}; expected {list(_REQUEST_KEYS)}"
            )
        td = TensorDict({STATE_KEY: self._state(request.get("state"))}, batch_size=[])
        for cam, img in self._images(request.get("images")).items():
            td.set(image_key(cam), img)
        text = request.get("instruction")
        if self.reads_instruction or text is not None:
            if not isinstance(text, str) or not text.strip():
                raise RequestError("instruction", f"expected a non-empty str, got {text!r}")
            td.set(INSTRUCTION_KEY, NonTensorData(text))
        return td, self._seed(request.get("seed"))

    def _images(self, images: Any) -> dict[str, torch.Tensor]:
        if not self.cameras:
            if images:
                raise RequestError("images", "this policy reads no camera; send none")
            return {}
        h, w = self.image_hw
        if not isinstance(images, Mapping):
            raise RequestError(
                "images", f"expected a map {{camera: uint8 ({h}, {w}, 3)}} for {list(self.cameras)}"
            )
        extra = sorted(str(c) for c in images if c not in self.cameras)
        if extra:
            raise RequestError(
                f"images/{extra[0]}", f"unknown camera(s) {extra}; expected {list(self.cameras)}"
            )
        out = {}
        for cam in self.cameras:
            key = f"images/{cam}"
            arr = images.get(cam)
            if arr is None:
                raise RequestError(key, f"missing camera; expected uint8 ({h}, {w}, 3)")
            if not isinstance(arr, np.ndarray) or arr.dtype != np.uint8 or arr.shape != (h, w, 3):
                raise RequestError(key, f"expected uint8 ({h}, {w}, 3), got {_describe(arr)}")
            out[cam] = torch.from_numpy(arr.copy()).permute(2, 0, 1).contiguous()  # (3, H, W)
        return out

    def _state(self, state: Any) -> torch.Tensor:
        want = f"float32 or float64 ({self.state_dim},)"
        if state is None:
            raise RequestError("state", f"missing; expected {want}")
        if not isinstance(state, np.ndarray) or state.dtype.name not in _STATE_DTYPES:
            raise RequestError("state", f"expected {want}, got {_describe(state)}")
        if state.shape != (self.state_dim,):
            raise RequestError("state", f"expected {want}, got shape {state.shape}")
        bad = np.flatnonzero(~np.isfinite(state))
        if bad.size:
            shown = bad[:8].tolist() + (["..."] if bad.size > 8 else [])
            raise RequestError(
                "state", f"{bad.size} non-finite value(s) (NaN/inf) at indices {shown}"
            )
        return torch.from_numpy(state.astype(np.float32))

    @staticmethod
    def _seed(seed: Any) -> int | None:
        if seed is None:
            return None
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise RequestError("seed", f"expected an int in [0, 2**63), got {seed!r}")
        return seed


def _describe(x: Any) -> str:
    if isinstance(x, np.ndarray):
        return f"{x.dtype} {x.shape}"
    return type(x).__name__
