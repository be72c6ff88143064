"""Normalization statistics in one streaming pass with bounded memory.

- Mean and std are exact (up to float64 rounding): batches are merged with Chan et al.'s parallel
  update of (count, mean, M2), so no value is kept. ``std`` is the population std (ddof = 0).
- The 1st/99th percentiles come from a uniform reservoir sample (Vitter's algorithm R) of at most
  ``reservoir_size`` rows (default 131072, i.e. 22 MB for the 42-D state). Below that size they are
  exact (``numpy.quantile``, linear interpolation). Above, the estimate of quantile ``q`` has a rank
  error with standard deviation ``sqrt(q (1 - q) / reservoir_size)``: 0.00027 for ``q = 0.01``, i.e.
  the reported 1st percentile lies between the true 0.95th and 1.05th percentiles (2 sigma).
  The reservoir's generator is seeded, so the statistics are deterministic.
"""

from __future__ import annotations

import numpy as np
import torch

from mopa_rl.normalization import NormStats

__all__ = ["StreamingStats"]


class StreamingStats:
    """Accumulates ``(n, D)`` batches; :meth:`result` gives a :class:`NormStats`."""

    def __init__(self, dim: int, *, reservoir_size: int = 131072, seed: int = 0) -> None:
        if reservoir_size < 1:
            raise ValueError(f"reservoir_size must be >= 1, got {reservoir_size}")
        self.dim = dim
        self.count = 0
        self._mean = np.zeros(dim, dtype=np.float64)
        self._m2 = np.zeros(dim, dtype=np.float64)
        self._reservoir = np.empty((reservoir_size, dim), dtype=np.float32)
        self._rng = np.random.default_rng(seed)

    def update(self, x: np.ndarray) -> None:
        """Add a batch ``(n, D)``."""
        x = np.asarray(x)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"expected a batch of shape (n, {self.dim}), got {x.shape}")
        n = x.shape[0]
        if n == 0:
            return
        x64 = x.astype(np.float64)
        mean_b = x64.mean(axis=0)
        m2_b = ((x64 - mean_b) ** 2).sum(axis=0)
        total = self.count + n
        delta = mean_b - self._mean
        self._mean += delta * (n / total)
        self._m2 += m2_b + delta**2 * (self.count * n / total)
        self._sample(x)
        self.count = total

    def _sample(self, x: np.ndarray) -> None:
        k = self._reservoir.shape[0]
        index = self.count + np.arange(x.shape[0])  # 0-based position of each row in the stream
        fill = index < k
        self._reservoir[index[fill]] = x[fill]
        rest = ~fill
        if not rest.any():
            return
        # Algorithm R: row i replaces a uniform slot j in [0, i] when j < k.
        slot = self._rng.integers(0, index[rest] + 1)
        keep = slot < k
        slots, rows = slot[keep], x[rest][keep]
        # Sequential semantics: when several rows of the batch pick one slot, the last one wins.
        _, first_from_end = np.unique(slots[::-1], return_index=True)
        last = len(slots) - 1 - first_from_end
        self._reservoir[slots[last]] = rows[last]

    def result(self) -> NormStats:
        """Mean, std, 1st and 99th percentiles, each ``(D,)``."""
        if self.count == 0:
            raise ValueError("no data: cannot compute normalization statistics of an empty stream")
        sample = self._reservoir[: min(self.count, self._reservoir.shape[0])]
        # column by column: a float64 copy of the whole reservoir would be this pass's RSS peak
        q01, q99 = np.stack(
            [np.quantile(col.astype(np.float64), [0.01, 0.99]) for col in sample.T], axis=1
        )
        return NormStats(
            mean=torch.from_numpy(self._mean.copy()),
            std=torch.from_numpy(np.sqrt(self._m2 / self.count)),
            q01=torch.from_numpy(q01),
            q99=torch.from_numpy(q99),
            count=self.count,
        )
