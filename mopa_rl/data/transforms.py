"""Replay-buffer transforms that complete a sampled demo row into a VLA training sample."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NonTensorData, NonTensorStack, TensorDictBase
from torchrl.envs.transforms import Transform

from mopa_rl.data.metadata import EpisodeTable
from mopa_rl.data.schema import EPISODE_ID_KEY, INSTRUCTION_ID_KEY, STEP_INDEX_KEY
from mopa_rl.data.storage import ShardedStorage
from mopa_rl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    INSTRUCTION_KEY,
    LABEL_CHUNK_IS_PAD_KEY,
    LABEL_CHUNK_KEY,
)

__all__ = ["EpisodeChunkTransform", "InstructionTextTransform"]


class EpisodeChunkTransform(Transform):
    """Adds the target chunk ``a[t .. t + H - 1]`` of each sampled row and its padding mask.

    Writes ``("vla_action", "chunk")`` ``float32 (B, H, D_a)`` and ``"action_is_pad"``
    ``bool (B, H)`` (True = padded). Steps past the episode's last action repeat it (as TorchRL's
    ``ActionChunkTransform`` pads) and are flagged; a chunk never reads the next episode. Only
    the action column is read for the ``H`` rows, never their images. A row stored with a label
    chunk of its own (``("label", "chunk")``, DAgger's chunk-consistent labels) gets that chunk
    and its padding instead.

    Args:
        horizon: ``H``.
        storage: the buffer's storage (the chunk rows are gathered from it).
        episodes: the buffer's episode table (kept by reference: appended episodes are seen).
    """

    def __init__(self, horizon: int, storage: ShardedStorage, episodes: EpisodeTable) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        super().__init__(
            in_keys=[EPISODE_ID_KEY, STEP_INDEX_KEY], out_keys=[ACTION_CHUNK_KEY, ACTION_IS_PAD_KEY]
        )
        self.horizon = horizon
        self._storage = storage
        self._episodes = episodes

    def chunk_rows(
        self, episode_id: torch.Tensor, step: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Storage rows ``(B, H)`` of each chunk and the padding mask ``(B, H)``."""
        start = self._episodes.start[episode_id].unsqueeze(-1)
        last = self._episodes.length[episode_id].unsqueeze(-1) - 1
        steps = step.unsqueeze(-1) + torch.arange(self.horizon)
        return start + torch.minimum(steps, last), steps > last

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        rows, pad = self.chunk_rows(tensordict.get(EPISODE_ID_KEY), tensordict.get(STEP_INDEX_KEY))
        chunk = self._storage.gather(ACTION_KEY, rows)
        # Rows stored with their own label chunk (appended DAgger rows, LABEL_CHUNK_KEY: the
        # demonstrator's H-step play-out from that state) train on it instead.
        first = rows[:, 0].contiguous()  # the sampled rows themselves
        has, labelled = self._storage.gather_present(LABEL_CHUNK_KEY, first)
        if labelled is not None:
            _, label_pad = self._storage.gather_present(LABEL_CHUNK_IS_PAD_KEY, first)
            chunk[has] = labelled[:, : self.horizon].to(chunk.dtype)
            pad[has] = label_pad[:, : self.horizon]
        tensordict.set(ACTION_CHUNK_KEY, chunk)
        tensordict.set(ACTION_IS_PAD_KEY, pad)
        return tensordict


class InstructionTextTransform(Transform):
    """Adds ``"language_instruction"``: a ``NonTensorStack`` of the ``(B,)`` sampled rows' strings.

    ``instructions`` is the buffer's table, kept by reference (appends may extend it).
    """

    def __init__(self, instructions: Sequence[str]) -> None:
        super().__init__(in_keys=[INSTRUCTION_ID_KEY], out_keys=[INSTRUCTION_KEY])
        self._table = instructions
        self._items: list[NonTensorData] = []
        self._device: torch.device | None = None

    def _cached_items(self, device: torch.device | None) -> list[NonTensorData]:
        # One NonTensorData per table entry, already on the batch's device: building 64 of them
        # (or moving a stack to the device) per batch costs more than gathering all the images.
        if device != self._device or len(self._items) != len(self._table):
            self._items = [NonTensorData(text, device=device) for text in self._table]
            self._device = device
        return self._items

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        items = self._cached_items(tensordict.device)
        ids = tensordict.get(INSTRUCTION_ID_KEY).tolist()
        tensordict.set(INSTRUCTION_KEY, NonTensorStack(*[items[i] for i in ids], stack_dim=0))
        return tensordict
