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
import torch.nn.functional as F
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
        """``(B, C, H, W)`` -> the same shape and dtype, each sample shifted independently."""
        if self.pad == 0:
            return images
        b, _, h, w = images.shape
        p = self.pad
        padded = F.pad(images.float(), (p, p, p, p), mode="replicate")
        offsets = torch.randint(
            0, 2 * p + 1, (b, 2), generator=self.generator, device=self.generator.device
        ).tolist()  # host ints to slice with
        out = torch.stack([padded[i, :, y : y + h, x : x + w] for i, (y, x) in enumerate(offsets)])
        return out.round().to(images.dtype)

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.pad == 0 or IMAGE_KEY not in batch.keys(True):
            return batch
        cams = batch.get(IMAGE_KEY)
        for cam in list(cams.keys()):
            cams.set(cam, self.shift(cams.get(cam)))
        return batch
