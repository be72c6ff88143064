"""The optional ``backend="lerobot"`` reader: episodes through the ``lerobot`` package itself.

For users whose environment has ``lerobot`` (it cannot sit in this project's: lerobot 0.4.x pins
torch < 2.11, docs/lerobot.md). Frames come from ``lerobot.datasets.lerobot_dataset.LeRobotDataset``
through TorchRL's ``LeRobotDatasetAdapter.from_external`` when that adapter is usable (it needs
lerobot >= 0.6.1), else from the dataset's own ``__getitem__``. Either way lerobot decodes the
videos (torchcodec or PyAV) and the episodes come out as :class:`LeRobotEpisode`, exactly what the
default pyarrow reader yields, so the conversion into the demo buffer is shared.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mopa_rl.data.lerobot_reader import LeRobotDatasetReader, LeRobotEpisode

__all__ = ["iter_native_episodes"]

Frame = Mapping[str, Any]


def _to_numpy(value: Any, feature: Mapping[str, Any]) -> np.ndarray:
    """One frame's value as stored by our reader: images ``uint8 (H, W, 3)``, scalars ``()``."""
    x = np.asarray(value.numpy() if hasattr(value, "numpy") else value)
    if feature["dtype"] in ("image", "video"):
        if x.dtype != np.uint8:  # lerobot returns float (3, H, W) in [0, 1]
            x = np.clip(np.rint(x * 255.0), 0, 255).astype(np.uint8)
        if x.shape[0] == 3 and x.shape[-1] != 3:
            x = x.transpose(1, 2, 0)
        return x
    return x.reshape(()) if tuple(feature["shape"]) == (1,) else x.reshape(-1)


def _task(value: Any) -> str:
    return str(getattr(value, "data", value))


def _frames(dataset: Any, keys: Sequence[str]) -> Callable[[int], Frame]:
    """``i -> {feature: value, "task": str}``, through TorchRL's adapter when it is usable."""
    try:
        from torchrl.data.datasets import LeRobotDatasetAdapter

        identity = {k: k for k in keys} | {"task": "task"}
        view = LeRobotDatasetAdapter(key_map=identity).from_external(dataset)
    except ImportError:  # torchrl's adapter requires lerobot >= 0.6.1
        return lambda i: dataset[i]

    def frame(i: int) -> Frame:
        td = view[i]
        return {k: td.get(k) for k in [*keys, "task"]}

    return frame


def iter_native_episodes(
    root: Path, keys: Sequence[str], reader: LeRobotDatasetReader, repo_id: str | None = None
) -> Iterator[LeRobotEpisode]:
    """Every episode of the dataset at ``root`` with the features ``keys``, read by lerobot."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as err:
        raise ImportError(
            "backend='lerobot' needs the lerobot package, which needs torch < 2.11 "
            "(docs/lerobot.md); the default backend='pyarrow' needs only the lerobot extra"
        ) from err
    dataset = LeRobotDataset(repo_id or f"local/{root.name}", root=root)
    frame = _frames(dataset, keys)
    for ep in reader.episodes:
        lo, hi = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        items = [frame(i) for i in range(lo, hi)]
        frames = {
            k: np.stack([_to_numpy(item[k], reader.features[k]) for item in items]) for k in keys
        }
        tasks = [_task(item["task"]) for item in items]
        yield LeRobotEpisode(int(ep["episode_index"]), frames, tasks, ep)
