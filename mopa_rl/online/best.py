"""The best DAgger iteration: the selection rule, early stopping, and ``OUT/best``.

An iteration's score is its held-out evaluation (``results.json`` of ``OUT/iter_k``): the suite's
macro-mean success first, the macro-mean of the skills' mean episode returns to break ties (it
moves before success does on a small budget); among equal scores the earliest iteration wins (it
had fewer fine-tuning steps). Iteration 0 is the imitation start, so a run whose fine-tuning only
hurt keeps the imitation checkpoint as its best.

Checkpoints of the training run rotate (``keep_last``), so the best one is kept apart:
``OUT/iter_k/checkpoint/`` is a copy made of hard links (no extra disk space; a plain copy across
file systems), and the symlink ``OUT/best`` points at it, replaced atomically like
``checkpoints/last``. ``scripts/evaluate.py checkpoint=OUT/best`` evaluates it.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mopa_rl.checkpoints import BEST_LINK, KEPT_CHECKPOINT, WEIGHTS

__all__ = ["BEST_LINK", "best_index", "keep_best", "patience_exhausted", "prune_kept", "score"]


def _macro_return(report: Mapping[str, Any]) -> float:
    """Mean over skills of the mean episode return; -inf when a skill has none recorded."""
    rets = [s.get("mean_return") for s in report.get("skills", {}).values()]
    if not rets or any(r is None or math.isnan(r) for r in rets):
        return -math.inf
    return sum(rets) / len(rets)


def score(report: Mapping[str, Any]) -> tuple[float, float]:
    """``(macro-mean success %, macro-mean return)`` of an evaluation report (``results.json``
    content); compared as a tuple: success first, return on ties."""
    # Rounded so that equal successes computed in a different order still tie.
    return round(float(report["mean"]), 9), _macro_return(report)


def best_index(iterations: Sequence[Mapping[str, Any]]) -> int:
    """Index in ``iterations`` (records with an ``"eval"`` report) of the best one: the highest
    :func:`score`, the earliest among equals."""
    if not iterations:
        raise ValueError("best_index: no evaluated iterations")
    best = 0
    for i, it in enumerate(iterations):
        if score(it["eval"]) > score(iterations[best]["eval"]):
            best = i
    return best


def patience_exhausted(iterations: Sequence[Mapping[str, Any]], patience: int) -> bool:
    """Early stop: the last ``patience`` iterations brought no new best (``patience <= 0``:
    never)."""
    if patience <= 0 or not iterations:
        return False
    return len(iterations) - 1 - best_index(iterations) >= patience


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:  # another file system, or links not allowed
        shutil.copy2(src, dst)


def keep_best(out: Path, iteration: int, checkpoint: Path) -> Path:
    """Make ``OUT/iter_<iteration>/checkpoint`` a copy of ``checkpoint`` (unless it is there) and
    point ``OUT/best`` at it; returns the kept folder.

    Idempotent, and each step is atomic (copy into a temporary folder, then rename; the link
    replaced with ``os.replace``). Former bests' copies stay until :func:`prune_kept`, called once
    the new best is recorded: a run killed in between still has the recorded best's copy, and
    calling this again for it repairs the link.
    """
    kept = out / f"iter_{iteration}" / KEPT_CHECKPOINT
    if not kept.is_dir():
        if not (checkpoint / WEIGHTS).is_file():
            raise FileNotFoundError(
                f"the best iteration's checkpoint {checkpoint} is gone (no {WEIGHTS}); "
                f"cannot keep it as {kept}"
            )
        tmp = kept.with_name(f".{KEPT_CHECKPOINT}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        kept.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(checkpoint, tmp, copy_function=_link_or_copy)
        tmp.rename(kept)
    link, link_tmp = out / BEST_LINK, out / f".{BEST_LINK}.tmp"
    if link_tmp.is_symlink() or link_tmp.exists():
        link_tmp.unlink()
    os.symlink(kept.relative_to(out), link_tmp)
    os.replace(link_tmp, link)
    return kept


def prune_kept(out: Path, iteration: int) -> None:
    """Remove the kept checkpoint copies of every iteration but ``iteration`` (former bests, or
    one a killed run kept for an iteration it never recorded)."""
    for old in out.glob(f"iter_*/{KEPT_CHECKPOINT}"):
        if old.parent.name != f"iter_{iteration}":
            shutil.rmtree(old, ignore_errors=True)
