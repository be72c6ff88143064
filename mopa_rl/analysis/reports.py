"""Writing the attention and representation analyses: figures, raw arrays and a JSON summary."""

from __future__ import annotations

import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mopa_rl.keys import image_key

from .attention import BRANCHES, AttentionMaps
from .io import write_json, write_npy
from .plots import plot_attention_frame, plot_cosine_heatmap, plot_tsne
from .representations import QueryStates, RepresentationSummary
from .sources import Frames

__all__ = ["branch_labels", "write_attention_report", "write_representation_report"]

_BANK_TITLES = {
    "mobile": "Mobile Query",
    "manip": "Manip Query",
    "shared": "Shared Query",
    "text": "P text tokens",
}
_BRANCH_NAMES = {"mobile": "Mobile branch", "manip": "Manip branch"}


def branch_labels(banks: Mapping[str, str]) -> tuple[str, str]:
    """Panel titles of the two branches (Mobile, Manip): the bank each one reads, and the branch
    too when that bank is not the branch's own (``shared_query``, ``direct_vlm``)."""
    labels = []
    for branch in BRANCHES:
        bank = _BANK_TITLES[banks[branch]]
        labels.append(bank if banks[branch] == branch else f"{bank} ({_BRANCH_NAMES[branch]})")
    return labels[0], labels[1]


def _title(info: Mapping[str, Any]) -> str:
    """Where a frame comes from, short enough for a figure title (the file name, not its path)."""
    parts = [f"{k}={Path(v).name if k == 'source' else v}" for k, v in info.items()]
    return textwrap.fill(", ".join(parts), width=90)


def write_attention_report(
    out: str | Path, frames: Frames, maps: AttentionMaps, settings: Mapping[str, Any]
) -> dict[str, Any]:
    """``frame_NNN.png`` per frame, ``attention_maps.npy`` ``(F, 2, C, rows, cols)``,
    ``frames.npy`` uint8 ``(F, C, H, W, 3)`` and ``attention.json``; returns the JSON payload."""
    out = Path(out)
    labels = branch_labels(maps.banks)
    pngs = []
    for i, info in enumerate(frames.info):
        images = {c: frames.td.get(image_key(c))[i] for c in maps.cameras}
        where = _title(info)
        pngs.append(
            plot_attention_frame(images, maps.maps[i], labels, out / f"frame_{i:03d}.png", where)
        )
    rgb = np.stack(
        [frames.td.get(image_key(c)).permute(0, 2, 3, 1).numpy() for c in maps.cameras], axis=1
    )
    write_npy(out / "attention_maps.npy", maps.maps.numpy().astype(np.float32))
    write_npy(out / "frames.npy", rgb)
    payload = {
        "settings": dict(settings),
        "axes": {
            "attention_maps.npy": "(frame, branch, camera, row, col)",
            "frames.npy": "(frame, camera, H, W, RGB)",
        },
        "branches": list(BRANCHES),
        "banks": dict(maps.banks),
        "panel_titles": list(labels),
        "cameras": list(maps.cameras),
        "grid": list(maps.maps.shape[-2:]),
        "layers": maps.layers,
        "heads": "mean over all attention heads",
        "value": "attention probability on each merged patch token, mean over the bank's query "
        "tokens, the heads and the layers listed (eager attention of the Qwen3-VL text decoder)",
        "frames": [
            {
                **info,
                "image_mass": {
                    b: dict(zip(maps.cameras, maps.image_mass[i, j].tolist(), strict=True))
                    for j, b in enumerate(BRANCHES)
                },
                "png": p.name,
            }
            for i, (info, p) in enumerate(zip(frames.info, pngs, strict=True))
        ],
    }
    write_json(out / "attention.json", payload)
    return payload


def write_representation_report(
    out: str | Path,
    states: QueryStates,
    summary: RepresentationSummary,
    settings: Mapping[str, Any],
) -> dict[str, Any]:
    """``cosine_heatmap.png``, ``tsne.png`` and ``query_analysis.json``; returns the JSON payload."""
    out = Path(out)
    plot_cosine_heatmap(
        summary.heatmap,
        summary.heatmap_manip,
        out / "cosine_heatmap.png",
        f"{summary.heatmap_manip} Manip + {summary.heatmap.shape[0] - summary.heatmap_manip} "
        f"Mobile query states",
    )
    plot_tsne(summary.tsne, summary.tsne_is_manip, out / "tsne.png")
    payload = {
        "settings": dict(settings),
        "variant": states.variant,
        "note": states.note,
        "counts": {
            "frames": states.frames,
            "query_tokens_per_branch": states.manip.shape[1],
            "hidden_size": states.manip.shape[2],
            "manip_states": states.frames * states.manip.shape[1],
            "mobile_states": states.frames * states.mobile.shape[1],
            "heatmap_states": int(summary.heatmap.shape[0]),
            "tsne_points": int(summary.tsne.shape[0]),
        },
        "mean_cosine": summary.mean_cosine,
        "slot_cosine": {
            "order": "Manip slots 0..q-1, then Mobile slots 0..q-1",
            "value": "mean over frames of the cosine between two slots of the same frame",
            "matrix": summary.slot_cosine.tolist(),
        },
        "heatmap_negative_cross_share": summary.negative_cross_share,
        "files": ["cosine_heatmap.png", "tsne.png"],
    }
    write_json(out / "query_analysis.json", payload)
    return payload
