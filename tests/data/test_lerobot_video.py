"""Video features: the lossless codec is exact, the lossy one stays within its stated tolerance."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mopa_rl.data.lerobot_video import decode_frames, encode_frames


def _smooth_frames(t: int, hw: tuple[int, int] = (32, 48)) -> np.ndarray:
    """Gradients whose brightness differs by 20 levels between frames: a misread frame shows."""
    y, x = np.mgrid[0 : hw[0], 0 : hw[1]]
    base = np.stack([x * 4, y * 4, (x + y) * 2], -1)
    levels = np.random.default_rng(0).permutation(t) * 20
    return np.stack([np.clip(base // 2 + lv, 0, 255) for lv in levels]).astype(np.uint8)


def test_lossless_video_decodes_bit_exactly_from_any_start(tmp_path: Path) -> None:
    frames = np.random.default_rng(1).integers(0, 256, (9, 32, 48, 3), dtype=np.uint8)
    encode_frames(tmp_path / "v.mp4", frames, fps=20)
    for start in (0, 1, 4, 8):
        got = decode_frames(tmp_path / "v.mp4", start / 20, 9 - start, 20, (32, 48))
        assert np.array_equal(got, frames[start:])


def test_lossy_video_stays_within_three_levels_on_average(tmp_path: Path) -> None:
    frames = _smooth_frames(10)
    encode_frames(tmp_path / "v.mp4", frames, fps=20, lossless=False)
    got = decode_frames(tmp_path / "v.mp4", 0.0, 10, 20, (32, 48))
    err = np.abs(got.astype(int)[:, None] - frames.astype(int)[None]).mean(axis=(2, 3, 4))
    assert (err.argmin(axis=1) == np.arange(10)).all()  # every frame is its own source's
    assert (
        np.diag(err).max() <= 3.0
    )  # the tolerance docs/lerobot.md states for lossless_video=false
