"""Writing camera frames to disk: image strips (PNG) and videos (MP4), atomically."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

__all__ = ["save_image_strip", "save_video", "side_by_side"]


def _hwc(frames: torch.Tensor) -> np.ndarray:
    """``uint8 (T, 3, H, W)`` -> ``(T, H, W, 3)`` numpy."""
    if frames.ndim != 4 or frames.shape[1] != 3 or frames.dtype != torch.uint8:
        raise ValueError(
            f"expected uint8 frames (T, 3, H, W), got {frames.dtype} {tuple(frames.shape)}"
        )
    return frames.permute(0, 2, 3, 1).cpu().numpy()


def side_by_side(frames: Mapping[str, torch.Tensor]) -> np.ndarray:
    """Cameras next to each other: ``{cam: (T, 3, H, W)}`` -> ``(T, H, W * n_cams, 3)``."""
    return np.concatenate([_hwc(f) for f in frames.values()], axis=2)


def save_image_strip(
    frames: Mapping[str, torch.Tensor], path: str | Path, columns: int = 8
) -> Path:
    """One row per camera, ``columns`` evenly spaced frames per row, labelled; writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    cams = list(frames)
    t = next(iter(frames.values())).shape[0]
    picks = np.linspace(0, t - 1, num=min(columns, t)).round().astype(int)
    fig, axes = plt.subplots(
        len(cams), len(picks), figsize=(1.6 * len(picks), 1.75 * len(cams)), squeeze=False
    )
    for r, cam in enumerate(cams):
        images = _hwc(frames[cam])
        for c, i in enumerate(picks):
            ax = axes[r][c]
            ax.imshow(images[i])
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"t={i}", fontsize=8)
            if c == 0:
                ax.set_ylabel(cam, fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)
    return path


def save_video(frames: np.ndarray, path: str | Path, fps: int = 20) -> Path:
    """``uint8 (T, H, W, 3)`` -> MP4 (H.264 through imageio-ffmpeg)."""
    import imageio.v2 as imageio

    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=1, quality=7) as writer:
        for frame in frames:
            writer.append_data(frame)
    tmp.replace(path)
    return path
