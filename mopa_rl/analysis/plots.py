"""Figures of the analyses (matplotlib, Agg backend; every file is written atomically)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from .io import save_figure

__all__ = [
    "plot_ablation",
    "plot_attention_frame",
    "plot_cosine_heatmap",
    "plot_tsne",
    "upsample_map",
]

#: The paper's colours for the two query types (t-SNE figure: orange Manip, purple Mobile).
BANK_COLOURS = {"manip": "#f28e2b", "mobile": "#7b3294"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def upsample_map(grid_map: torch.Tensor, size: tuple[int, int]) -> np.ndarray:
    """A token-grid map ``(rows, cols)`` -> ``(H, W)`` (bilinear: each token covers a square of
    ``p * m`` pixels, and a smooth overlay reads better than blocks)."""
    x = grid_map.float()[None, None]
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)[0, 0].numpy()


def plot_attention_frame(
    images: Mapping[str, torch.Tensor],
    maps: torch.Tensor,
    labels: Sequence[str],
    path: str | Path,
    title: str = "",
    alpha: float = 0.55,
) -> Path:
    """One frame: a row per camera, columns ``labels[0] | RGB | labels[1]`` (Mobile | RGB | Manip).

    Args:
        images: camera -> uint8 ``(3, H, W)``.
        maps: ``(2, C, rows, cols)`` attention per merged patch token (branch, camera).
        labels: the two branches' panel titles.
        alpha: opacity of the heat map over the image.

    Each camera's two maps share one colour scale (0 to their joint maximum), so the panels show
    where each bank looks and which looks harder; the raw values are in the ``.npy``.
    """
    plt = _pyplot()
    cams = list(images)
    fig, axes = plt.subplots(len(cams), 3, figsize=(7.5, 2.6 * len(cams)), squeeze=False)
    for r, cam in enumerate(cams):
        rgb = images[cam].permute(1, 2, 0).cpu().numpy()
        size = rgb.shape[:2]
        peak = float(maps[:, r].max()) or 1.0
        heat = [upsample_map(maps[b, r] / peak, size) for b in range(2)]
        for c, (ax, what) in enumerate(zip(axes[r], (0, "rgb", 1), strict=True)):
            ax.imshow(rgb)
            if what != "rgb":
                ax.imshow(heat[what], cmap="jet", alpha=alpha, vmin=0.0, vmax=1.0)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title((labels[0], "RGB", labels[1])[c], fontsize=9)
        axes[r][0].set_ylabel(cam, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_cosine_heatmap(cos: np.ndarray, n_manip: int, path: str | Path, title: str = "") -> Path:
    """Cosine-similarity heatmap of query states ordered Manip then Mobile (``cos (N, N)``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    im = ax.imshow(cos, cmap="RdBu_r", vmin=-1.0, vmax=1.0, interpolation="nearest")
    n = cos.shape[0]
    ax.axhline(n_manip - 0.5, color="k", lw=0.8)  # the bank boundary
    ax.axvline(n_manip - 0.5, color="k", lw=0.8)
    ticks = [n_manip / 2, n_manip + (n - n_manip) / 2]
    ax.set_xticks(ticks, ["Manip", "Mobile"])
    ax.set_yticks(ticks, ["Manip", "Mobile"], rotation=90, va="center")
    fig.colorbar(im, ax=ax, fraction=0.046, label="cosine similarity")
    ax.set_title(title or "query states: cosine similarity", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_tsne(points: np.ndarray, is_manip: np.ndarray, path: str | Path, title: str = "") -> Path:
    """t-SNE projection ``(N, 2)`` coloured by bank (``is_manip (N,)`` bool)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.8, 4.4))
    for bank, sel in (("manip", is_manip), ("mobile", ~is_manip)):
        label = "Manip Query" if bank == "manip" else "Mobile Query"
        ax.scatter(*points[sel].T, s=6, alpha=0.7, c=BANK_COLOURS[bank], label=label, lw=0)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(fontsize=8, markerscale=2)
    ax.set_title(title or "query states: t-SNE", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_ablation(rows: Sequence[Mapping[str, Any]], path: str | Path, reference: str) -> Path:
    """Horizontal bars of average success (%) and mean return per variant; the reference is dark.

    ``rows``: dicts with ``variant``, ``label``, ``success`` and ``mean_return`` (None: failed).
    """
    plt = _pyplot()
    done = [r for r in rows if r.get("success") is not None]
    fig, axes = plt.subplots(1, 2, figsize=(10, 0.45 * max(len(done), 1) + 1.4), sharey=True)
    labels = [r["label"] for r in done]
    colours = ["#1f4e79" if r["variant"] == reference else "#8fb3d9" for r in done]
    for ax, key, name, fmt in (
        (axes[0], "success", "average success (%)", ".1f"),
        (axes[1], "mean_return", "mean return", ".2f"),
    ):
        values = [float(r[key]) for r in done]
        ax.barh(range(len(done)), values, color=colours)
        for y, v in enumerate(values):
            ax.text(v, y, f" {v:{fmt}}", va="center", fontsize=7)
        ax.set_xlabel(name)
        ax.margins(x=0.18)
    axes[0].set_xlim(0, 112)  # success is a percentage: the same scale for every table
    axes[0].set_yticks(range(len(done)), labels, fontsize=8)
    axes[0].invert_yaxis()
    fig.tight_layout()
    return save_figure(fig, path)
