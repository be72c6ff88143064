"""The demo replay buffer: converted MS-HAB demonstrations sampled as VLA training chunks.

:func:`~mopa_rl.data.factory.make_demo_buffer` converts the sources once (cached,
:mod:`mopa_rl.data.cache`) and returns a :class:`DemoReplayBuffer`, a TorchRL
:class:`~torchrl.data.TensorDictReplayBuffer` whose ``sample()`` gives ``(B,)`` TensorDicts with

- ``("observation", "image", <cam>)`` ``uint8 (B, 3, H, W)`` for the embodiment's cameras,
  ``("observation", "state")`` ``float32 (B, S)``, ``"action"`` ``float32 (B, A)`` (the step's own
  whole-body action; Fetch on MS-HAB: S = 42, A = 11; the dual-arm robot: S = 18, A = 17);
- ``("vla_action", "chunk")`` ``float32 (B, H, A)`` and ``"action_is_pad"`` ``bool (B, H)``;
- ``"language_instruction"`` (a ``NonTensorStack`` of ``B`` strings), ``"instruction_id"``,
  ``"skill_id"``, ``"episode_id"``, ``"step_index"`` (trace a sample with
  :meth:`DemoReplayBuffer.trace`), ``"terminated"``/``"truncated"``/``"done"``/``"success"``/``"fail"``
  ``bool (B, 1)``, and TorchRL's ``"index"`` (the storage row).

Appending (DAgger): :meth:`DemoReplayBuffer.append_episode` writes new episodes to shards of a
``ShardedStorage`` in the buffer's ``append_dir`` (:mod:`mopa_rl.data.append`), never into the
shared cache entry; nothing already stored is copied.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter
from torchrl.envs.transforms import Compose

from mopa_rl.data.append import AppendStore
from mopa_rl.data.convert import episode_rows
from mopa_rl.data.metadata import DemoMetadata
from mopa_rl.data.sampler import DemoSampler
from mopa_rl.data.schema import EPISODE_ID_KEY, STEP_INDEX_KEY, row_template
from mopa_rl.data.storage import ShardedStorage
from mopa_rl.data.transforms import EpisodeChunkTransform, InstructionTextTransform
from mopa_rl.keys import (
    ACTION_KEY,
    FAIL_KEY,
    LABEL_CHUNK_IS_PAD_KEY,
    LABEL_CHUNK_KEY,
    STATE_KEY,
    SUCCESS_KEY,
    TERMINATED_KEY,
    TRUNCATED_KEY,
    image_key,
)
from mopa_rl.normalization import NormStats

__all__ = ["DemoReplayBuffer"]


def _rows_as_batch(data: TensorDictBase) -> TensorDictBase:
    """Collate: ``ShardedStorage.get`` already returns the batch as one TensorDict."""
    return data


def _flag(td: TensorDictBase, key: NestedKey, t: int) -> torch.Tensor:
    """Flag ``key`` of an appended episode as ``bool (T,)``; all False when absent."""
    value = td.get(key, None)
    return torch.zeros(t, dtype=torch.bool) if value is None else value.reshape(t).bool().clone()


_FLAGS = {
    "terminated": TERMINATED_KEY,
    "truncated": TRUNCATED_KEY,
    "success": SUCCESS_KEY,
    "fail": FAIL_KEY,
}


class DemoReplayBuffer(TensorDictReplayBuffer):
    """A TorchRL buffer over converted demonstrations (see the module docstring for sample keys).

    Attributes:
        meta: :class:`~mopa_rl.data.metadata.DemoMetadata` (skill/instruction tables, episode table,
            normalization stats, provenance).
        horizon: the chunk length ``H``.

    ``state_dict()`` is the *sampling* state only (a few hundred bytes of tensors and ints, safe for
    ``torch.load(weights_only=True)``): the rows are files on disk, found again from the sources.
    Loading it makes the buffer continue the exact sample stream it was saved from.
    """

    def __init__(
        self,
        *,
        storage: ShardedStorage,
        meta: DemoMetadata,
        horizon: int,
        sampler: DemoSampler,
        batch_size: int,
        generator: torch.Generator,
        prefetch: int = 0,
        append_store: AppendStore | None = None,
    ) -> None:
        if prefetch not in (0, 1):
            # More than one prefetch thread may draw batches out of order: the stream would depend
            # on thread timing, and a resumed run could not reproduce it.
            raise ValueError(f"prefetch must be 0 or 1 (deterministic order), got {prefetch}")
        self.meta = meta
        self.horizon = horizon
        self._append_store = append_store
        self._consumed = 0
        transform = Compose(
            EpisodeChunkTransform(horizon, storage, meta.episodes),
            InstructionTextTransform(meta.instructions),
        )
        super().__init__(
            storage=storage,
            sampler=sampler,
            writer=ImmutableDatasetWriter(),
            collate_fn=_rows_as_batch,
            transform=transform,
            batch_size=batch_size,
            generator=generator,
            prefetch=prefetch or None,
        )

    # -- tables -----------------------------------------------------------------------------
    @property
    def norm_stats(self) -> dict[str, NormStats]:
        """``{"state": NormStats (S,), "action": NormStats (A,)}`` of the converted demos."""
        return self.meta.norm_stats

    @property
    def skills(self) -> list[str]:
        return self.meta.skills

    @property
    def instructions(self) -> list[str]:
        return self.meta.instructions

    def trace(self, sample: TensorDictBase) -> list[dict[str, Any]]:
        """Where each sampled row comes from: source ``file#traj``, step, skill, instruction."""
        out = []
        for e, t in zip(
            sample.get(EPISODE_ID_KEY).tolist(), sample.get(STEP_INDEX_KEY).tolist(), strict=True
        ):
            ep = self.meta.episodes
            out.append(
                {
                    "episode_id": e,
                    "step_index": t,
                    "source": ep.source[e],
                    "seed": ep.seed[e],
                    "skill": self.meta.skills[int(ep.skill_id[e])],
                    "instruction": self.meta.instructions[int(ep.instruction_id[e])],
                }
            )
        return out

    # -- sampling state ---------------------------------------------------------------------
    def sample(self, *args: Any, **kwargs: Any) -> Any:
        out = super().sample(*args, **kwargs)
        self._consumed += 1
        self.sampler.forget_before(self._consumed)  # the draw log stays a few entries long
        return out

    def state_dict(self) -> dict[str, Any]:
        return {
            "sampler": self.sampler.state_at(self._consumed),
            "rows": len(self),
            "key": self.meta.key,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Continue the stream saved by :meth:`state_dict` (before any ``sample()`` if prefetching)."""
        if state_dict["key"] != self.meta.key:
            raise ValueError(
                f"sampler state belongs to demo buffer {state_dict['key']!r}, not {self.meta.key!r}"
            )
        if state_dict["rows"] != len(self):
            raise ValueError(
                f"sampler state was saved with {state_dict['rows']} rows, the buffer has {len(self)}: "
                "the sample stream would differ (reopen it with the same append_dir)"
            )
        if self._prefetch and self._consumed:
            raise RuntimeError(
                "load_state_dict must come before the first sample() of a prefetching buffer"
            )
        self.sampler.load_state_dict(state_dict["sampler"])
        self._consumed = int(state_dict["sampler"]["draws"])

    # -- appending --------------------------------------------------------------------------
    def _check_append(self, td: TensorDictBase) -> int:
        if td.batch_dims != 1 or td.shape[0] < 1:
            raise ValueError(
                f"append_episode expects a TensorDict of shape (T,) with T >= 1, got {tuple(td.shape)}"
            )
        template = row_template(
            self.meta.cameras, self.meta.image_hw, self.meta.state_dim, self.meta.action_dim
        )
        for key in [image_key(c) for c in self.meta.cameras] + [STATE_KEY, ACTION_KEY]:
            value = td.get(key, None)
            want = template.get(key)
            if value is None:
                raise KeyError(
                    f"append_episode: missing {key!r}, expected {want.dtype} {tuple(want.shape)} per step"
                )
            if value.dtype != want.dtype or value.shape[1:] != want.shape:
                raise ValueError(
                    f"append_episode: {key!r} is {value.dtype} {tuple(value.shape)}, expected {want.dtype} (T, *{tuple(want.shape)})"
                )
            if value.is_floating_point() and not torch.isfinite(value).all():
                raise ValueError(f"append_episode: {key!r} has non-finite values")
        return int(td.shape[0])

    def _label_chunks(self, td: TensorDictBase, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The training chunk of each appended row ``(T, H, A)`` and its padding ``(T, H)``: the
        episode's given ``("label", "chunk")`` cut to the buffer's ``H``, or else the chunk of
        its own next actions (what a demo row gets). Every appended row stores one, so the
        shards of a session share one layout whichever labels their episodes came with."""
        chunk = td.get(LABEL_CHUNK_KEY, None)
        if chunk is None:
            action = td.get(ACTION_KEY).float()
            steps = torch.arange(t).unsqueeze(-1) + torch.arange(self.horizon)
            return action[steps.clamp(max=t - 1)], steps > t - 1
        want = (t, self.horizon, self.meta.action_dim)
        pad = td.get(LABEL_CHUNK_IS_PAD_KEY, None)
        if (
            chunk.ndim != 3
            or chunk.shape[0] != t
            or chunk.shape[1] < self.horizon
            or (chunk.shape[2] != self.meta.action_dim)
        ):
            raise ValueError(
                f"append_episode: {LABEL_CHUNK_KEY!r} is {tuple(chunk.shape)}, expected (T, H', A) "
                f"with T={t}, H' >= the buffer's horizon {self.horizon}, A={self.meta.action_dim} "
                f"(at least {want})"
            )
        if pad is None or pad.dtype != torch.bool or tuple(pad.shape) != tuple(chunk.shape[:2]):
            raise ValueError(
                f"append_episode: {LABEL_CHUNK_KEY!r} needs {LABEL_CHUNK_IS_PAD_KEY!r} bool "
                f"{tuple(chunk.shape[:2])}, got "
                f"{None if pad is None else (pad.dtype, tuple(pad.shape))}"
            )
        if not torch.isfinite(chunk).all():
            raise ValueError(f"append_episode: {LABEL_CHUNK_KEY!r} has non-finite values")
        return chunk[:, : self.horizon].float().clone(), pad[:, : self.horizon].clone()

    def append_episode(
        self,
        td: TensorDictBase,
        *,
        skill: str,
        instruction: str,
        source: str = "appended",
        seed: int | None = None,
    ) -> int:
        """Add one episode of ``T`` steps; returns its ``episode_id``. Needs ``append_dir``.

        ``td`` holds ``("observation", "image", <cam>)`` ``uint8 (T, 3, H, W)``,
        ``("observation", "state")`` ``(T, S)`` and ``"action"`` ``(T, A)`` (e.g. demonstrator
        labels of visited states), optionally ``terminated``/``truncated``/``success``/``fail`` ``bool (T,)``
        and a label chunk per step (``("label", "chunk")`` ``(T, H', A)`` with ``H' >= H`` and
        ``("label", "chunk_is_pad")`` ``bool (T, H')``: DAgger's chunk-consistent labels, which
        sampled rows then train on instead of the chunk of the next rows' actions).
        Normalization statistics stay those of the converted demos.
        """
        if self._append_store is None:
            raise RuntimeError(
                "this demo buffer was opened without append_dir: appended rows would have nowhere to live"
            )
        t = self._check_append(td)
        chunk, chunk_pad = self._label_chunks(td, t)
        storage: ShardedStorage = self.storage
        with self._replay_lock:
            if storage.free_rows() < t:
                storage.add_shard(self._append_store.new_shard(t), writable=True)
            for table, value in ((self.meta.skills, skill), (self.meta.instructions, instruction)):
                if value not in table:
                    table.append(value)
            flags = {name: _flag(td, key, t) for name, key in _FLAGS.items()}
            images = {c: td.get(image_key(c)) for c in self.meta.cameras}
            ids = {
                "episode_id": len(self.meta.episodes),
                "skill_id": self.skills.index(skill),
                "instruction_id": self.instructions.index(instruction),
            }
            rows = episode_rows(images, td.get(STATE_KEY), td.get(ACTION_KEY), flags, **ids)
            rows.set(LABEL_CHUNK_KEY, chunk)
            rows.set(LABEL_CHUNK_IS_PAD_KEY, chunk_pad)
            # The table entry first: a row must never be visible before its episode is known.
            self.meta.episodes.add(
                len(storage), t, ids["skill_id"], ids["instruction_id"], source, seed
            )
            storage.append(rows)
            self._commit_appended()
        return ids["episode_id"]

    def _commit_appended(self) -> None:
        n_demo = len(self.storage.shards) - len(self._append_store.shards)
        n_base = sum(s["episodes"] for s in self.meta.sources)
        rows = [len(s) for s in self.storage.shards[n_demo:]]
        appended = self.meta.episodes.slice_from(n_base)
        self._append_store.commit(rows, appended, self.meta.skills, self.meta.instructions)
