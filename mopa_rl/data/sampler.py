"""Which rows a demo buffer samples: uniform over steps, or balanced over skills; resumable.

Each sampled row is a chunk *start* ``t``: the chunk itself is built from the episode table by
:class:`~mopa_rl.data.transforms.EpisodeChunkTransform`, so any row is a valid start and a chunk
never spans two episodes. This is why TorchRL's ``SliceSampler`` (+ ``ActionChunkTransform``) is
not used: it returns ``H`` consecutive *rows* per sample, i.e. ``H`` images per camera where MoPA
needs one, and near an episode's end it shortens or shifts the slice instead of padding it.

Determinism: draws use only the buffer's ``torch.Generator`` (``ReplayBuffer(generator=...)``
hands it to the sampler as ``_rng``). Resume: the generator state before each draw is logged, so
the state at the point where ``c`` batches were *consumed* is known even when prefetching threads
have drawn ahead (:meth:`DemoSampler.state_at`).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Literal

import torch
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

from mopa_rl.data.schema import SKILL_ID_KEY

__all__ = ["DemoSampler", "SamplingMode"]

SamplingMode = Literal["uniform", "skill_balanced"]
_STATE_FILE = "demo_sampler_state.pt"


class DemoSampler(Sampler):
    """Row sampler of demo buffers.

    Args:
        mode: ``"uniform"``: every stored step equally likely; ``"skill_balanced"``: a skill drawn
            uniformly among those present, then a step uniformly within it (each skill gets
            ``1 / n_skills`` of the samples whatever its number of steps).
        appended_fraction: share of every batch drawn uniformly from the rows appended after the
            ``base_rows`` converted demo rows (DAgger / online rollouts), the rest by ``mode``
            from the demo rows. ``0`` treats all rows alike. Without it a few thousand online
            states among tens of thousands of demo rows are almost never sampled (RLPD-style
            symmetric sampling uses 0.5). While nothing is appended every row is a demo row.
        base_rows: number of converted demo rows (they come first in the storage).
    """

    requires_shared_state = True  # the draw log must stay with the buffer that consumes batches

    def __init__(
        self,
        mode: SamplingMode = "uniform",
        appended_fraction: float = 0.0,
        base_rows: int | None = None,
    ) -> None:
        if mode not in ("uniform", "skill_balanced"):
            raise ValueError(f"sampling mode must be 'uniform' or 'skill_balanced', got {mode!r}")
        if not 0.0 <= appended_fraction < 1.0:
            raise ValueError(f"appended_fraction must be in [0, 1), got {appended_fraction}")
        if appended_fraction > 0 and base_rows is None:
            raise ValueError("appended_fraction > 0 needs base_rows (the number of demo rows)")
        self.mode = mode
        self.appended_fraction = appended_fraction
        self.base_rows = base_rows
        self._draws = 0
        self._log: dict[int, torch.Tensor] = {}
        self._lock = threading.Lock()
        self._skills: tuple[int, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = (
            None
        )

    # -- drawing ----------------------------------------------------------------------------
    def _generator(self) -> torch.Generator:
        if self._rng is None:
            raise RuntimeError(
                "DemoSampler draws only from the buffer's generator: build the buffer with generator=..."
            )
        return self._rng

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """Row indices ``int64 (batch_size,)``."""
        n = len(storage)
        if n == 0:
            raise RuntimeError("cannot sample from an empty demo buffer")
        rng = self._generator()
        with self._lock:
            self._log[self._draws] = rng.get_state()
            self._draws += 1
            base = n
            if self.appended_fraction > 0 and n > self.base_rows:
                base = self.base_rows
            k = round(self.appended_fraction * batch_size) if base < n else 0
            if self.mode == "uniform":
                demo = torch.randint(base, (batch_size - k,), generator=rng)
            else:
                demo = self._balanced(storage, base, batch_size - k, rng)
            if k == 0:
                return demo, {}
            online = torch.randint(base, n, (k,), generator=rng)
            return torch.cat([demo, online]), {}

    def _skill_index(self, storage: Storage, n: int) -> tuple[torch.Tensor, ...]:
        """Rows grouped by skill: (rows sorted by skill, count per skill, start of each group, skills present)."""
        if self._skills is None or self._skills[0] != n:
            rows = torch.arange(n)
            skill = (
                storage.gather(SKILL_ID_KEY, rows)
                if hasattr(storage, "gather")
                else storage.get(rows).get(SKILL_ID_KEY)
            )
            order = torch.argsort(skill, stable=True)
            counts = torch.bincount(skill)
            starts = counts.cumsum(0) - counts
            self._skills = (n, order, counts, starts, counts.nonzero().squeeze(-1))
        return self._skills[1:]

    def _balanced(
        self, storage: Storage, n: int, batch_size: int, rng: torch.Generator
    ) -> torch.Tensor:
        order, counts, starts, present = self._skill_index(storage, n)
        skill = present[torch.randint(len(present), (batch_size,), generator=rng)]
        u = torch.rand(batch_size, generator=rng, dtype=torch.float64)
        k = torch.minimum((u * counts[skill]).long(), counts[skill] - 1)
        return order[starts[skill] + k]

    # -- resume -----------------------------------------------------------------------------
    def forget_before(self, consumed: int) -> None:
        """Drop the logged states of draws before ``consumed``: those batches are used."""
        with self._lock:
            for old in [d for d in self._log if d < consumed]:
                del self._log[old]

    def state_at(self, consumed: int) -> dict[str, Any]:
        """The state that makes the next draw the ``consumed``-th one (0-based) of this stream."""
        self.forget_before(consumed)
        with self._lock:
            rng = self._log.get(consumed)
            if rng is None:
                if consumed != self._draws:
                    raise RuntimeError(
                        f"no generator state logged for draw {consumed} (draws so far: {self._draws})"
                    )
                rng = self._generator().get_state()
            return {"draws": consumed, "rng_state": rng.clone(), "mode": self.mode}

    def state_dict(self) -> dict[str, Any]:
        return self.state_at(self._draws)

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if state_dict["mode"] != self.mode:
            raise ValueError(
                f"sampler state was saved in mode {state_dict['mode']!r}, this sampler uses {self.mode!r}"
            )
        with self._lock:
            self._generator().set_state(state_dict["rng_state"])
            self._draws = int(state_dict["draws"])
            self._log.clear()

    # -- TorchRL sampler protocol -----------------------------------------------------------
    def _empty(self) -> None:
        self._skills = None

    def dumps(self, path: str | Path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        torch.save(self.state_dict(), path / _STATE_FILE)

    def loads(self, path: str | Path) -> None:
        self.load_state_dict(torch.load(Path(path) / _STATE_FILE, weights_only=True))

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state.pop("_lock", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(mode={self.mode!r}, draws={self._draws})"
