"""Normalization statistics shared by the data pipeline (which computes them) and the policy
(which owns them and saves them with its weights).

Two modes, as in the flow-matching VLA literature:

- ``"meanstd"``: ``(x - mean) / std``;
- ``"quantile"``: the 1st..99th percentile range mapped affinely onto ``[-1, 1]`` (openpi's choice,
  robust to outliers in long-tailed actions such as gripper commands).

Dimensions with (near) zero spread, e.g. a state entry that is always 0 in a task, pass through
unchanged apart from the shift, so that normalizing never divides by zero. ``min_scale`` floors the
scale of dimensions the data barely moves: Fetch's wrist roll has an action std of 0.0014 in
top-down MiniHAB demos, so the demonstrator's corrections on states off the demos (DAgger labels,
0.17 std) would become normalized targets of about 100 that swamp every other dimension's loss, and a
learner's state a little off the demos would become an input far outside what the model saw.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from torch import nn

__all__ = ["NormStats", "Normalizer"]

NormMode = Literal["meanstd", "quantile", "identity"]
_EPS = 1e-6


@dataclass
class NormStats:
    """Per-dimension statistics of one quantity (state or action), each ``(D,)`` float32."""

    mean: torch.Tensor
    std: torch.Tensor
    q01: torch.Tensor
    q99: torch.Tensor
    count: int = 0

    def __post_init__(self) -> None:
        shapes = {k: tuple(getattr(self, k).shape) for k in ("mean", "std", "q01", "q99")}
        if len(set(shapes.values())) != 1 or len(next(iter(shapes.values()))) != 1:
            raise ValueError(f"NormStats fields must all be 1-D of one size, got {shapes}")
        for k in ("mean", "std", "q01", "q99"):
            v = getattr(self, k).detach().to(torch.float32).cpu()
            if not torch.isfinite(v).all():
                raise ValueError(f"NormStats.{k} has non-finite entries: {v.tolist()}")
            setattr(self, k, v)

    @property
    def dim(self) -> int:
        return int(self.mean.shape[0])

    def to_dict(self) -> dict[str, list[float] | int]:
        return {k: getattr(self, k).tolist() for k in ("mean", "std", "q01", "q99")} | {
            "count": self.count
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, object], *, source: str = "<dict>") -> NormStats:
        missing = [k for k in ("mean", "std", "q01", "q99") if k not in data]
        if missing:
            raise KeyError(f"{source}: normalization stats lack {missing}")
        return cls(
            **{
                k: torch.tensor(data[k], dtype=torch.float32) for k in ("mean", "std", "q01", "q99")
            },
            count=int(data.get("count", 0)),
        )

    @classmethod
    def identity(cls, dim: int) -> NormStats:
        """Stats that make both modes the identity map (mean 0, std 1, quantiles -1/1)."""
        return cls(torch.zeros(dim), torch.ones(dim), -torch.ones(dim), torch.ones(dim))

    @staticmethod
    def save_json(stats: Mapping[str, NormStats], path: str | Path) -> None:
        """Write ``{"state": ..., "action": ...}`` atomically (temporary file, then rename)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps({k: v.to_dict() for k, v in stats.items()}, indent=1))
        tmp.replace(path)

    @staticmethod
    def load_json(path: str | Path) -> dict[str, NormStats]:
        path = Path(path)
        data = json.loads(path.read_text())
        return {k: NormStats.from_dict(v, source=f"{path}[{k!r}]") for k, v in data.items()}


class Normalizer(nn.Module):
    """Affine normalizer ``y = (x - shift) / scale`` whose parameters are buffers (saved in the
    module's state dict, hence with the policy's safetensors weights).

    Args:
        stats: statistics of the quantity, ``(D,)`` each.
        mode: ``"meanstd"``, ``"quantile"`` or ``"identity"``.
        min_scale: floor of the scale, in the quantity's own units (0: only the zero-spread
            rule above). Ignored by ``"identity"``.
    """

    def __init__(
        self, stats: NormStats, mode: NormMode = "meanstd", min_scale: float = 0.0
    ) -> None:
        super().__init__()
        if mode not in ("meanstd", "quantile", "identity"):
            raise ValueError(f"normalization mode must be meanstd|quantile|identity, got {mode!r}")
        if not min_scale >= 0.0:
            raise ValueError(f"min_scale must be >= 0, got {min_scale}")
        self.mode = mode
        if mode == "meanstd":
            shift, scale = stats.mean, stats.std
        elif mode == "quantile":
            shift, scale = (stats.q99 + stats.q01) / 2, (stats.q99 - stats.q01) / 2
        else:
            shift, scale = torch.zeros(stats.dim), torch.ones(stats.dim)
        scale = torch.where(scale.abs() < _EPS, torch.ones_like(scale), scale)
        if mode != "identity" and min_scale > 0.0:
            scale = scale.clamp_min(min_scale)
        self.register_buffer("shift", shift.clone())
        self.register_buffer("scale", scale.clone())

    @property
    def dim(self) -> int:
        return int(self.shift.shape[0])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalize ``(..., D)``."""
        return (x - self.shift.to(x.dtype)) / self.scale.to(x.dtype)

    normalize = forward

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        """Inverse map ``(..., D)``."""
        return y * self.scale.to(y.dtype) + self.shift.to(y.dtype)
