"""Atomic writes: every file is written next to its target and renamed into place, so a killed
analysis leaves either the previous file or the new one, never half of one."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["save_figure", "write_json", "write_npy", "write_text"]


def _tmp(path: Path) -> Path:
    # Same folder (a rename across file systems is not atomic) and the same suffix (matplotlib and
    # numpy pick the format from it).
    return path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(path)
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def write_json(path: str | Path, data: Any) -> Path:
    """``json.dumps(data, indent=1)`` written atomically (NaN is refused: it is not JSON)."""
    return write_text(path, json.dumps(data, indent=1, allow_nan=False) + "\n")


def write_npy(path: str | Path, array: np.ndarray) -> Path:
    """``np.save`` written atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(path)
    with open(tmp, "wb") as f:
        np.save(f, array)
    os.replace(tmp, path)
    return path


def save_figure(fig: Any, path: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure atomically and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(path)
    try:
        fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    os.replace(tmp, path)
    return path
