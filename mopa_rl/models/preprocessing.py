"""Qwen-VL image preprocessing in torch on uint8 batches (no PIL, no torchvision).

For image sizes that need no resize this is numerically equal to transformers'
``Qwen2VLImageProcessorPil`` (Qwen3-VL's processor): rescale by 1/255, normalize per channel,
patchify into rows of ``C * temporal_patch * patch * patch`` values ordered so that each group of
``merge x merge`` neighbouring patches is contiguous, the single frame repeated over the temporal
patch. ``resize_to`` upsamples with torch's bicubic interpolation, which is close to but not bit-equal
with PIL's resampling (the real Qwen3-VL processor upsamples 128 px camera images to 256 px).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ImagePreprocessor"]


class ImagePreprocessor(nn.Module):
    """uint8 ``(N, 3, H, W)`` -> ``pixel_values (N * gh * gw, 3 * t * p * p)``, ``grid_thw (N, 3)``.

    Args:
        patch_size: vision patch side ``p`` (16 for Qwen3-VL).
        merge_size: spatial merge ``m`` (2): sides must be multiples of ``p * m``.
        temporal_patch_size: ``t`` (2); a still image is repeated ``t`` times.
        mean, std: per-channel normalization after rescaling to [0, 1].
        resize_to: square side to resize to first, or ``None``.
    """

    def __init__(
        self,
        patch_size: int = 16,
        merge_size: int = 2,
        temporal_patch_size: int = 2,
        mean: Sequence[float] = (0.5, 0.5, 0.5),
        std: Sequence[float] = (0.5, 0.5, 0.5),
        resize_to: int | None = None,
    ) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.merge_size = merge_size
        self.temporal_patch_size = temporal_patch_size
        self.resize_to = resize_to
        factor = patch_size * merge_size
        if resize_to is not None and resize_to % factor:
            raise ValueError(
                f"resize_to={resize_to} must be a multiple of patch x merge = {factor}"
            )
        # Plain floats, not buffers: a policy cast to bf16 must not round the statistics.
        self.mean = tuple(float(v) for v in mean)
        self.std = tuple(float(v) for v in std)

    def output_size(self, height: int, width: int) -> tuple[int, int]:
        """Image size after the optional resize."""
        return (self.resize_to, self.resize_to) if self.resize_to else (height, width)

    def tokens_per_image(self, height: int, width: int) -> int:
        """Vision tokens the LLM sees per image: ``(H / p) (W / p) / m^2``."""
        h, w = self.output_size(height, width)
        return (h // self.patch_size) * (w // self.patch_size) // self.merge_size**2

    def check_size(self, height: int, width: int, what: str = "image") -> None:
        """Raise when an image of this size cannot be patchified."""
        factor = self.patch_size * self.merge_size
        h, w = self.output_size(height, width)
        if h % factor or w % factor:
            raise ValueError(
                f"{what}: size {height}x{width} must be a multiple of patch x merge = {factor} "
                "(or set backbone.resize_to)"
            )

    @staticmethod
    def _patch_rows(x: torch.Tensor, p: int, m: int) -> torch.Tensor:
        """``(N, C, H, W)`` -> ``(N gh gw, C, p, p)``: patches in Qwen's order (each group of
        ``m x m`` neighbouring patches contiguous), any dtype."""
        n, c, h, w = x.shape
        gh, gw = h // p, w // p
        x = x.reshape(n, c, gh // m, m, p, gw // m, m, p)
        x = x.permute(0, 2, 5, 3, 6, 1, 4, 7)  # (N, gh/m, gw/m, m, m, C, p, p)
        return x.reshape(n * gh * gw, c, p, p)

    def forward(
        self, images: torch.Tensor, repeat_frames: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Patchify a batch of same-size images.

        Args:
            images: uint8 ``(N, 3, H, W)``.
            repeat_frames: repeat the still frame over the temporal patch, as Qwen's processor
                does (rows of ``3 * t * p * p``). False gives rows of ``3 * p * p``, the frame
                once: :class:`~mopa_rl.models.backbone.LinearPatchEmbed` folds its temporal kernel
                for them (the same embedding, without writing every pixel ``t`` times).

        Returns:
            ``pixel_values`` float32 ``(N * gh * gw, 3 * t * p * p)`` (or ``3 * p * p``) with
            ``gh = H / p``, and ``grid_thw`` int64 ``(N, 3)`` rows ``[1, gh, gw]``.
        """
        if images.dtype != torch.uint8 or images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(
                f"expected uint8 images (N, 3, H, W), got {images.dtype} {tuple(images.shape)}"
            )
        n, c, h, w = images.shape
        self.check_size(h, w)
        p, m, t = self.patch_size, self.merge_size, self.temporal_patch_size
        if self.resize_to is not None and (h, w) != (self.resize_to, self.resize_to):
            # Division (not multiplication by 1/255) is what matches the reference bit for bit.
            x = images.to(torch.float32).div_(255.0)
            size = (self.resize_to, self.resize_to)
            x = F.interpolate(x, size=size, mode="bicubic", align_corners=False).clamp(0.0, 1.0)
            h, w = size
            x = self._patch_rows(x, p, m)
        else:
            # Reorder the uint8 pixels into patch rows first (a quarter of the bytes to move),
            # then convert: the same elementwise operations, so the same bits.
            x = self._patch_rows(images, p, m).to(torch.float32).div_(255.0)
        gh, gw = h // p, w // p
        mean = torch.tensor(self.mean, device=x.device).view(1, c, 1, 1)
        std = torch.tensor(self.std, device=x.device).view(1, c, 1, 1)
        # In place: the same operations (the same bits) without more image-sized buffers.
        x = x.sub_(mean).div_(std)  # (N gh gw, C, p, p)
        if not repeat_frames:
            grid = torch.tensor([1, gh, gw], dtype=torch.long, device=images.device)
            return x.reshape(n * gh * gw, c * p * p), grid.expand(n, 3).contiguous()
        x = x.unsqueeze(2).expand(-1, c, t, p, p)  # the still frame repeated over t
        pixel_values = x.reshape(n * gh * gw, c * t * p * p)
        grid = torch.tensor([1, gh, gw], dtype=torch.long, device=images.device)
        return pixel_values, grid.expand(n, 3).contiguous()
