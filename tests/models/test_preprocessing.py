"""Torch preprocessing equals transformers' Qwen2-VL image processor for no-resize sizes."""

from __future__ import annotations

import pytest
import torch
from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

from mopa_rl.models.preprocessing import ImagePreprocessor

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


@pytest.mark.parametrize(
    ("height", "width", "mean", "std"),
    [
        (64, 96, (0.5,) * 3, (0.5,) * 3),
        (128, 128, (0.5,) * 3, (0.5,) * 3),
        (64, 64, CLIP_MEAN, CLIP_STD),
    ],
)
def test_matches_qwen2vl_processor(height: int, width: int, mean, std) -> None:
    g = torch.Generator().manual_seed(height * 1000 + width)
    images = torch.randint(0, 256, (3, 3, height, width), dtype=torch.uint8, generator=g)
    reference = Qwen2VLImageProcessorPil(
        patch_size=16,
        merge_size=2,
        temporal_patch_size=2,
        image_mean=list(mean),
        image_std=list(std),
        size={"shortest_edge": 32 * 32, "longest_edge": 512 * 512},  # no resize for these sizes
    )
    ref = reference(
        [im.numpy() for im in images], return_tensors="pt", input_data_format="channels_first"
    )
    pixels, grid = ImagePreprocessor(16, 2, 2, mean, std)(images)
    assert torch.equal(grid, ref["image_grid_thw"])
    assert torch.equal(pixels, ref["pixel_values"])  # bit for bit


def test_tokens_per_image_and_resize() -> None:
    pre = ImagePreprocessor(resize_to=256)
    assert pre.tokens_per_image(128, 128) == 64  # as the released processor gives for 128 px
    pixels, grid = pre(torch.zeros(2, 3, 128, 128, dtype=torch.uint8))
    assert grid.tolist() == [[1, 16, 16]] * 2
    assert pixels.shape == (2 * 256, 3 * 2 * 16 * 16)
    assert torch.allclose(pixels, torch.full_like(pixels, -1.0))


def test_bad_images_raise() -> None:
    pre = ImagePreprocessor()
    with pytest.raises(ValueError, match="uint8"):
        pre(torch.zeros(1, 3, 64, 64))
    with pytest.raises(ValueError, match="multiple of patch x merge = 32"):
        pre(torch.zeros(1, 3, 60, 64, dtype=torch.uint8))
    with pytest.raises(ValueError, match="resize_to"):
        ImagePreprocessor(resize_to=100)
