"""A TorchRL storage made of several memory-mapped shards, so a demo buffer can grow.

The converted demonstrations are one shard (a :class:`~torchrl.data.LazyMemmapStorage` reopened
zero-copy from the cache; never written again, since other runs may share it). Episodes appended
later (DAgger's visited states with demonstrator labels) go to further shards that live in a
folder of the caller's choosing: the shared cache is never modified, appending never copies the images
already stored, and a full shard is followed by a new one (the growth strategy).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase, is_tensor_collection
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.storages import Storage, TensorStorage

from mopa_rl.data.pages import prefetch_rows, release_pages

__all__ = ["ShardedStorage"]

_STATE_FILE = "sharded_storage.json"


def _gather_rows(leaf: torch.Tensor, rows: np.ndarray) -> torch.Tensor:
    """``leaf[rows]`` through numpy, single-threaded on purpose.

    TensorDict indexing of a ``(N, 3, H, W)`` uint8 leaf is ~5x slower than a row gather, and
    torch's ``index_select`` runs on the intra-op thread pool: with the cores busy (training, other
    processes) its barriers stall, measured here at a 125-195 ms mean per batch instead of 3 ms.
    """
    return torch.from_numpy(leaf.numpy()[rows])


class ShardedStorage(Storage):
    """Rows of several :class:`~torchrl.data.replay_buffers.storages.TensorStorage` shards,
    concatenated: shard ``k``'s rows follow shard ``k - 1``'s. Only the last shard can take new
    rows, and only if it was added with ``writable=True``.
    """

    def __init__(self, shards: Sequence[TensorStorage], *, last_writable: bool = False) -> None:
        if not shards:
            raise ValueError("ShardedStorage needs at least one shard")
        super().__init__(max_size=sum(s.max_size for s in shards))
        self._shards: list[TensorStorage] = list(shards)
        self._writable = last_writable
        self._views: dict[int, tuple[int, TensorDictBase]] = {}
        self._common: tuple[tuple[int, ...] | None, list[NestedKey] | None] = (None, None)

    # -- shards -----------------------------------------------------------------------------
    @property
    def shards(self) -> tuple[TensorStorage, ...]:
        return tuple(self._shards)

    def add_shard(self, shard: TensorStorage, *, writable: bool) -> None:
        """Append a shard (its rows follow the current ones); ``writable`` lets it take new rows."""
        self._shards.append(shard)
        self._writable = writable
        self.max_size = sum(s.max_size for s in self._shards)
        self._bump_mutation_revision()

    def free_rows(self) -> int:
        """Rows the last shard can still take (0 when it is read-only)."""
        last = self._shards[-1]
        return last.max_size - len(last) if self._writable else 0

    def append(self, data: TensorDictBase) -> torch.Tensor:
        """Write ``data`` (``(T,)`` rows) after the last row; returns their global indices ``(T,)``."""
        t = data.shape[0]
        if t > self.free_rows():
            raise RuntimeError(
                f"the last shard has room for {self.free_rows()} rows, {t} requested: add a shard first"
            )
        last, start = self._shards[-1], len(self)
        local = len(last)
        last.set(slice(local, local + t), data)
        release_pages(last.get(slice(local, local + t)))  # keep RSS bounded over long DAgger runs
        self._bump_mutation_revision()
        return torch.arange(start, start + t)

    # -- reading ----------------------------------------------------------------------------
    def __len__(self) -> int:
        return sum(len(s) for s in self._shards)

    def _bounds(self) -> torch.Tensor:
        return torch.tensor([0, *[len(s) for s in self._shards]]).cumsum(0)

    def _split(self, index: torch.Tensor) -> list[tuple[int, torch.Tensor, torch.Tensor]]:
        """``[(shard, positions in index, local rows)]`` for the shards ``index`` touches."""
        bounds = self._bounds()
        if index.numel() and (index.min() < 0 or index.max() >= bounds[-1]):
            raise IndexError(f"row index out of range [0, {int(bounds[-1])})")
        if len(self._shards) == 1:
            return [(0, torch.arange(index.numel()), index)]
        shard = torch.bucketize(index, bounds[1:], right=True)
        parts = []
        for s in shard.unique().tolist():
            pos = (shard == s).nonzero().squeeze(-1)
            parts.append((s, pos, index[pos] - bounds[s]))
        return parts

    def _as_index(self, index: Any) -> torch.Tensor:
        if isinstance(index, slice):
            return torch.arange(len(self))[index]
        return torch.as_tensor(index, dtype=torch.int64)

    def _view(self, s: int) -> TensorDictBase:
        """Shard ``s``'s committed rows as a TensorDict of views, cached while its length holds."""
        n = len(self._shards[s])
        cached = self._views.get(s)
        if cached is None or cached[0] != n:
            cached = (n, self._shards[s].get(slice(0, n)))
            self._views[s] = cached
        return cached[1]

    def _common_keys(self) -> list[NestedKey] | None:
        """The leaf keys every shard has, or ``None`` when all shards have the same keys.

        Appended shards carry columns the converted demos lack (``("label", "chunk")``): a row
        read spans shards, so it returns the common columns; :meth:`gather_present` reads the
        others where they exist."""
        n = tuple(len(s) for s in self._shards)
        if self._common[0] != n:
            filled = [i for i, rows in enumerate(n) if rows]  # an unwritten lazy shard has no keys
            sets = [set(self._view(i).keys(True, True)) for i in filled] or [set()]
            common = set.intersection(*sets)
            self._common = (n, None if all(k == common for k in sets) else sorted(common, key=str))
        return self._common[1]

    def _take(self, s: int, local: torch.Tensor) -> TensorDictBase:
        view = self._view(s)
        common = self._common_keys() if len(self._shards) > 1 else None
        if common is not None:
            view = view.select(*common)
        for leaf in view.values(include_nested=True, leaves_only=True):
            prefetch_rows(leaf, local)  # all image reads in flight at once when not cached
        rows = local.numpy()
        return view.apply(lambda x: _gather_rows(x, rows), batch_size=[local.numel()])

    def get(self, index: Any) -> TensorDictBase:
        """Rows at ``index`` (int, slice, sequence or tensor of global row indices, any shape)."""
        if isinstance(index, int | slice) and len(self._shards) == 1:
            return self._shards[0].get(index)
        idx = self._as_index(index)
        flat = idx.reshape(-1)
        parts = self._split(flat)
        if len(parts) == 1:
            out = self._take(parts[0][0], parts[0][2])
        else:
            gathered = torch.cat([self._take(s, local) for s, _, local in parts])
            out = gathered[torch.cat([pos for _, pos, _ in parts]).argsort()]
        return out.reshape(idx.shape) if idx.ndim != 1 else out

    def gather(self, key: NestedKey, index: torch.Tensor) -> torch.Tensor:
        """Column ``key`` at global rows ``index`` (any shape), reading no other column."""
        flat = index.reshape(-1)
        parts = self._split(flat)
        columns = [_gather_rows(self._view(s).get(key), local.numpy()) for s, _, local in parts]
        out = (
            columns[0]
            if len(parts) == 1
            else torch.cat(columns)[torch.cat([pos for _, pos, _ in parts]).argsort()]
        )
        return out.reshape(*index.shape, *out.shape[1:])

    def gather_present(
        self, key: NestedKey, index: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Column ``key`` at the rows of ``index`` ``(N,)`` whose shard has it: returns the mask
        of those rows ``bool (N,)`` and their values ``(M, ...)`` in ``index`` order (``None``
        when no row has it)."""
        parts = self._split(index.reshape(-1))
        mask = torch.zeros(index.numel(), dtype=torch.bool)
        found = []
        for s, pos, local in parts:
            view = self._view(s)
            if key in view.keys(True, True):
                mask[pos] = True
                found.append((pos, _gather_rows(view.get(key), local.numpy())))
        if not found:
            return mask, None
        values = torch.cat([v for _, v in found])
        return mask, values[torch.cat([p for p, _ in found]).argsort()]

    # -- TorchRL storage protocol -----------------------------------------------------------
    def set(self, cursor: Any, data: Any, *, set_cursor: bool = True) -> None:
        """Overwrite existing rows of the writable last shard (new rows go through :meth:`append`)."""
        idx = self._as_index(cursor).reshape(-1)
        parts = self._split(idx)
        last = len(self._shards) - 1
        if not self._writable or any(s != last for s, _, _ in parts):
            raise RuntimeError(
                "ShardedStorage: only rows of the writable last shard can be overwritten"
            )
        _, pos, local = parts[0]
        self._shards[last].set(
            local, data[pos] if is_tensor_collection(data) else data, set_cursor=False
        )
        self._bump_mutation_revision()

    def contains(self, item: Any) -> torch.Tensor | bool:
        idx = torch.as_tensor(item)
        inside = (idx >= 0) & (idx < len(self))
        return bool(inside) if idx.ndim == 0 else inside

    def state_dict(self) -> dict[str, Any]:
        """The shard lengths only: the rows themselves are files on disk, not checkpoint state."""
        return {"shard_rows": [len(s) for s in self._shards]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        rows = [len(s) for s in self._shards]
        if list(state_dict["shard_rows"]) != rows:
            raise ValueError(
                f"storage has shards of {rows} rows, the state was saved with {state_dict['shard_rows']}"
            )

    def dumps(self, path: str | Path) -> None:
        """Record the shard lengths: the rows already are files on disk, nothing is copied."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        (path / _STATE_FILE).write_text(json.dumps(self.state_dict()))

    def loads(self, path: str | Path) -> None:
        self.load_state_dict(json.loads((Path(path) / _STATE_FILE).read_text()))

    def _empty(self) -> None:
        raise RuntimeError(
            "ShardedStorage holds converted demonstrations on disk; it cannot be emptied"
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(shards={[len(s) for s in self._shards]}, rows={len(self)})"
