"""Writing training checkpoints: atomic, resumable, and loadable without unpickling code.

The layout is :mod:`mopa_rl.checkpoints`' (which also finds and loads checkpoints). A checkpoint is
a directory ``<run>/checkpoints/step_<N>/`` holding

- the policy exactly as :func:`mopa_rl.models.checkpoint.save_policy` writes it
  (``config.json``, ``backbone_config.json``, ``tokenizer/``, ``model.safetensors`` with the
  normalization statistics), so a checkpoint is also a policy directory;
- ``ema.safetensors``: the EMA weights, when EMA is on;
- ``trainer_state.pt``: optimizer, scheduler, sampler and RNG states and the step; only tensors and
  plain Python values, read back with ``torch.load(weights_only=True)``;
- ``meta.json``: step, time, world size and the run's resolved config.

It is written to a hidden temporary directory and renamed into place; then the symlink
``<run>/checkpoints/last`` is replaced atomically. A run killed at any moment leaves ``last``
pointing at a complete checkpoint, so the newest weights are always at
``<run>/checkpoints/last/model.safetensors``.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file

from mopa_rl.checkpoints import (
    EMA_WEIGHTS,
    LAST,
    META,
    STEP_PREFIX,
    TRAINER_STATE,
    checkpoints_dir,
    step_dir,
)
from mopa_rl.models.checkpoint import save_policy

__all__ = [
    "capture_rng_state",
    "clean_partial_checkpoints",
    "load_trainer_state",
    "restore_rng_state",
    "save_checkpoint",
]


def capture_rng_state() -> dict[str, Any]:
    """Every RNG a training step touches, as tensors and plain values."""
    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": _python_state_to_plain(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: Mapping[str, Any]) -> None:
    """Inverse of :func:`capture_rng_state`."""
    torch.set_rng_state(state["torch"])
    npy = state["numpy"]
    np.random.set_state(
        (
            "MT19937",
            npy["keys"].numpy().astype(np.uint32),
            npy["pos"],
            npy["has_gauss"],
            npy["cached_gaussian"],
        )
    )
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _python_state_to_plain(state: tuple) -> list:
    version, internal, gauss = state
    return [version, list(internal), gauss]


def _step_dirs(ckpt_root: Path) -> list[Path]:
    dirs = [p for p in ckpt_root.glob(f"{STEP_PREFIX}*") if p.is_dir() and not p.is_symlink()]
    return sorted(dirs, key=lambda p: int(p.name[len(STEP_PREFIX) :]))


def _fsync_tree(path: Path) -> None:
    for p in path.rglob("*"):
        if p.is_file():
            with open(p, "rb") as f:
                os.fsync(f.fileno())


def save_checkpoint(
    run_dir: str | Path,
    step: int,
    *,
    policy: torch.nn.Module,
    trainer_state: Mapping[str, Any],
    policy_state: Mapping[str, torch.Tensor] | None = None,
    ema_state: Mapping[str, torch.Tensor] | None = None,
    meta: Mapping[str, Any] | None = None,
    keep_last: int = 2,
) -> Path:
    """Write checkpoint ``step`` atomically and point ``last`` at it.

    Args:
        run_dir: the run's output directory.
        policy: the (unwrapped) policy; written with its own ``save_policy``.
        policy_state: full weights to write instead of ``policy.state_dict()`` (FSDP).
        trainer_state: optimizer/scheduler/sampler/RNG states (tensors and plain values only).
        ema_state: EMA weights, if any.
        meta: JSON-serialisable run information (the resolved config, ...).
        keep_last: number of step directories kept (older ones are deleted); at least 1.
    """
    root = checkpoints_dir(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    final = step_dir(run_dir, step)
    tmp = root / f".tmp-{final.name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    save_policy(policy, tmp, None if policy_state is None else dict(policy_state))
    if ema_state is not None:
        save_file(
            {k: v.detach().contiguous().cpu() for k, v in ema_state.items()},
            tmp / EMA_WEIGHTS,
        )
    torch.save(dict(trainer_state, step=step), tmp / TRAINER_STATE)
    info = {"step": step, "time": time.time(), **dict(meta or {})}
    (tmp / META).write_text(json.dumps(info, indent=1, default=str))
    _fsync_tree(tmp)
    if final.exists():  # re-saving the same step (e.g. the final step after a periodic save)
        shutil.rmtree(final)
    tmp.rename(final)
    link_tmp = root / f".last-{os.getpid()}"
    if link_tmp.is_symlink() or link_tmp.exists():
        link_tmp.unlink()
    os.symlink(final.name, link_tmp)
    os.replace(link_tmp, root / LAST)
    for old in _step_dirs(root)[: -max(keep_last, 1)]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def clean_partial_checkpoints(run_dir: str | Path) -> list[Path]:
    """Delete temporary directories left by a run killed while saving; returns what was removed."""
    root = checkpoints_dir(run_dir)
    removed = [p for p in root.glob(".tmp-*")] + [p for p in root.glob(".last-*")]
    for p in removed:
        if p.is_symlink() or p.is_file():
            p.unlink()
        else:
            shutil.rmtree(p, ignore_errors=True)
    return removed


def load_trainer_state(ckpt_dir: str | Path) -> dict[str, Any]:
    """The trainer state of a checkpoint (``weights_only``: no code is unpickled)."""
    path = Path(ckpt_dir) / TRAINER_STATE
    if not path.is_file():
        raise FileNotFoundError(f"{ckpt_dir} is not a training checkpoint (no {TRAINER_STATE})")
    return torch.load(path, map_location="cpu", weights_only=True)
