"""Image augmentation for imitation training: random shifts of every camera image.

With a few dozen demonstrations per skill a policy memorizes the exact pixels of the training
frames and its actions degrade on unseen layouts. A random shift of a few pixels (pad by
replicating the border, then crop back at a random offset; DrQ, Kostrikov et al. 2020, and the
random crops of Diffusion Policy) is the standard cheap remedy. Shifts are drawn independently
per sample and per camera from the augmenter's own generator, whose state training checkpoints
save, so a resumed run sees the same shifts as an uninterrupted one.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from mopa_rl.keys import IMAGE_KEY

__all__ = ["RandomShift"]


class RandomShift:
    """Shifts each ``uint8 (B, 3, H, W)`` image under ``("observation", "image")`` by up to
    ``pad`` pixels in each direction (in place in the tensordict; shapes and dtype unchanged).

    Args:
        pad: largest shift in pixels (``0`` leaves images untouched).
        generator: source of the shifts (a CPU generator avoids a device sync per batch).
    """

    def __init__(self, pad: int, generator: torch.Generator) -> None:
        if pad < 0:
            raise ValueError(f"image shift pad must be >= 0 pixels, got {pad}")
        self.pad = pad
        self.generator = generator

    def shift(self, images: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` -> the same shape and dtype, each sample shifted independently.

        The crop of the replicate-padded image at offset ``(y, x)`` is a gather: output pixel
        ``(i, j)`` reads input pixel ``(clamp(i + y - pad), clamp(j + x - pad))``. Gathering the
        uint8 pixels directly gives the same values as padding in float and cropping (the earlier
        implementation), at a quarter of the cost (no float copy, no per-sample slicing loop,
        no host read-back of the offsets).
        """
        if self.pad == 0:
            return images
        b, _, h, w = images.shape
        p = self.pad
        offsets = torch.randint(
            0, 2 * p + 1, (b, 2), generator=self.generator, device=self.generator.device
        ).to(images.device)
        dev = images.device
        rows = (torch.arange(h, device=dev)[None] + offsets[:, :1] - p).clamp_(0, h - 1)  # (B, H)
        cols = (torch.arange(w, device=dev)[None] + offsets[:, 1:] - p).clamp_(0, w - 1)  # (B, W)
        c = images.shape[1]
        # One gather over the flattened pixels (the same index for every channel).
        idx = (rows[:, :, None] * w + cols[:, None, :]).view(b, 1, h * w).expand(b, c, h * w)
        return images.reshape(b, c, h * w).gather(2, idx).view(b, c, h, w)

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.pad == 0 or IMAGE_KEY not in batch.keys(True):
            return batch
        cams = batch.get(IMAGE_KEY)
        for cam in list(cams.keys()):
            cams.set(cam, self.shift(cams.get(cam)))
        return batch
