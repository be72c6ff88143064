"""Memory-map hygiene: bounded resident memory when writing, parallel I/O when reading.

Pages a process writes through a shared file mapping stay mapped, hence counted in its RSS, until
the kernel needs the memory: converting a 10 GB source would show a 20+ GB RSS although nothing is
held. ``madvise(MADV_DONTNEED)`` on a *shared file* mapping only drops this process's page-table
entries; the data lives on in the page cache and the file ("subsequent accesses ... repopulate the
memory contents from the up-to-date contents of the underlying mapped file", madvise(2)). Linux
only; elsewhere :func:`release_pages` does nothing.

Reading random rows of a map whose pages are not cached costs one synchronous disk read per page
fault, one after another: 128 images of a batch at ~5 ms each on this VM's disk. Announcing the
rows first with ``madvise(MADV_WILLNEED)`` lets the kernel issue all the reads at once (measured
here: 460-1000 ms per cold batch of 64 x 2 images without, 45-155 ms with). The advice is free
when the rows are cached. :func:`prefetch_rows` does this for large rows (images) only.
"""

from __future__ import annotations

import ctypes
import mmap
import sys

import torch
from tensordict import TensorDictBase

__all__ = ["prefetch_rows", "release_pages"]

_MADV_WILLNEED = 3
_MADV_DONTNEED = 4
_LIBC = None
if sys.platform.startswith("linux"):
    _LIBC = ctypes.CDLL(None, use_errno=True)
    _LIBC.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    _LIBC.madvise.restype = ctypes.c_int


def _release(tensor: torch.Tensor) -> None:
    nbytes = tensor.numel() * tensor.element_size()
    if _LIBC is None or nbytes == 0:
        return
    start = tensor.data_ptr()
    aligned = start - start % mmap.PAGESIZE
    if _LIBC.madvise(aligned, nbytes + start - aligned, _MADV_DONTNEED) != 0:
        raise OSError(ctypes.get_errno(), "madvise(MADV_DONTNEED) failed on a memory-mapped leaf")


def release_pages(td: TensorDictBase) -> None:
    """Unmap (from this process only) the pages of every contiguous memory-mapped leaf of ``td``."""
    for leaf in td.values(include_nested=True, leaves_only=True):
        if getattr(leaf, "filename", None) is not None and leaf.is_contiguous():
            _release(leaf)


def prefetch_rows(tensor: torch.Tensor, rows: torch.Tensor, *, min_row_bytes: int = 32768) -> None:
    """Start reading rows ``rows`` of a memory-mapped ``(N, ...)`` leaf (asynchronous, advisory).

    Leaves with rows under ``min_row_bytes`` are skipped: their rows share pages and readahead
    serves them.
    """
    if _LIBC is None or getattr(tensor, "filename", None) is None or not tensor.is_contiguous():
        return
    row_bytes = tensor[0].numel() * tensor.element_size() if tensor.ndim else 0
    if row_bytes < min_row_bytes:
        return
    base = tensor.data_ptr()
    for row in rows.tolist():
        start = base + row * row_bytes
        aligned = start - start % mmap.PAGESIZE
        _LIBC.madvise(
            aligned, row_bytes + start - aligned, _MADV_WILLNEED
        )  # advice: errors ignored
