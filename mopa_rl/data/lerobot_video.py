"""Video features of a LeRobot dataset: mp4 files written and read with imageio-ffmpeg.

``lossless=True`` (the default) encodes with ``libx264rgb -qp 0``: H.264's lossless RGB profile,
so frames decode bit-exactly (the round-trip test asserts equality). ``lossless=False`` is what
lerobot records by default in spirit (H.264 yuv420p, lossy, small files; lerobot 0.4 itself picks
AV1): expect per-pixel errors of a few levels (docs/lerobot.md gives the measured tolerance).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["decode_frames", "encode_frames", "video_info"]


def _codec(lossless: bool) -> dict[str, Any]:
    if lossless:
        return {"codec": "libx264rgb", "pix_fmt_out": "rgb24", "output_params": ["-qp", "0"]}
    return {"codec": "libx264", "pix_fmt_out": "yuv420p", "output_params": ["-crf", "18"]}


def encode_frames(path: Path, frames: np.ndarray, fps: int, *, lossless: bool = True) -> None:
    """Write ``uint8 (T, H, W, 3)`` frames to ``path`` (mp4, ``fps`` frames per second).

    Keyframes every 2 frames (lerobot's ``g=2``): random access decodes at most one extra frame.
    """
    import imageio_ffmpeg

    _, h, w, _ = frames.shape
    opts = _codec(lossless)
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (w, h),
        fps=fps,
        codec=opts["codec"],
        pix_fmt_in="rgb24",
        pix_fmt_out=opts["pix_fmt_out"],
        output_params=[*opts["output_params"], "-g", "2"],
        macro_block_size=1,
        ffmpeg_log_level="error",
    )
    writer.send(None)
    for frame in frames:
        writer.send(np.ascontiguousarray(frame))
    writer.close()


def decode_frames(
    path: Path, start_s: float, count: int, fps: float, hw: tuple[int, int]
) -> np.ndarray:
    """``count`` frames from ``start_s`` seconds on, ``uint8 (count, H, W, 3)``.

    Seeks half a frame early: ffmpeg returns the first frame at or after the seek time, and a
    timestamp written as a float may sit a hair after the frame it names.
    """
    import imageio_ffmpeg

    h, w = hw
    seek = max(0.0, start_s - 0.5 / fps)
    reader = imageio_ffmpeg.read_frames(
        str(path), input_params=["-ss", f"{seek:.6f}"], output_params=["-frames:v", str(count)]
    )
    meta = next(reader)
    if tuple(meta["size"]) != (w, h):
        raise ValueError(f"{path}: video frames are {meta['size']} (W, H), expected {(w, h)}")
    frames = [np.frombuffer(buf, np.uint8).reshape(h, w, 3) for buf in reader]
    if len(frames) != count:
        raise ValueError(f"{path}: {len(frames)} frames from {start_s:.4f} s, expected {count}")
    return np.stack(frames)


def video_info(hw: tuple[int, int], fps: int, *, lossless: bool) -> dict[str, Any]:
    """The ``info`` entry lerobot records for a video feature."""
    return {
        "video.height": hw[0],
        "video.width": hw[1],
        "video.codec": "h264",
        "video.pix_fmt": "gbrp" if lossless else "yuv420p",
        "video.is_depth_map": False,
        "video.fps": fps,
        "video.channels": 3,
        "has_audio": False,
    }
