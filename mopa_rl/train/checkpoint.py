"""Training checkpoints: atomic, resumable, and loadable without unpickling code.

A checkpoint is a directory ``<run>/checkpoints/step_<N>/`` holding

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
from safetensors.torch import load_file, save_file

__all__ = [
    "capture_rng_state",
    "clean_partial_checkpoints",
    "latest_checkpoint",
    "load_ema_state",
    "load_trainer_state",
    "resolve_checkpoint",
    "restore_rng_state",
    "save_checkpoint",
]

_STEP_PREFIX = "step_"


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
    dirs = [p for p in ckpt_root.glob(f"{_STEP_PREFIX}*") if p.is_dir() and not p.is_symlink()]
    return sorted(dirs, key=lambda p: int(p.name[len(_STEP_PREFIX) :]))


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The directory ``<run>/checkpoints/last`` resolves to, or ``None`` when there is none."""
    last = Path(run_dir) / "checkpoints" / "last"
    if last.is_symlink() or last.exists():
        target = last.resolve()
        if (target / "trainer_state.pt").is_file():
            return target
        raise FileNotFoundError(f"{last} points to {target}, which is not a complete checkpoint")
    return None


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder given itself or a training run folder (its newest checkpoint)."""
    p = Path(path)
    if (p / "model.safetensors").is_file() and (p / "meta.json").is_file():
        return p
    last = latest_checkpoint(p) if p.is_dir() else None
    if last is None:
        raise FileNotFoundError(
            f"checkpoint={path}: neither a checkpoint folder (model.safetensors + meta.json) nor a "
            "training run with checkpoints/last"
        )
    return last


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
    from mopa_rl.models.checkpoint import save_policy

    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"{_STEP_PREFIX}{step:08d}"
    tmp = root / f".tmp-{final.name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    save_policy(policy, tmp, None if policy_state is None else dict(policy_state))
    if ema_state is not None:
        save_file(
            {k: v.detach().contiguous().cpu() for k, v in ema_state.items()},
            tmp / "ema.safetensors",
        )
    torch.save(dict(trainer_state, step=step), tmp / "trainer_state.pt")
    info = {"step": step, "time": time.time(), **dict(meta or {})}
    (tmp / "meta.json").write_text(json.dumps(info, indent=1, default=str))
    _fsync_tree(tmp)
    if final.exists():  # re-saving the same step (e.g. the final step after a periodic save)
        shutil.rmtree(final)
    tmp.rename(final)
    link_tmp = root / f".last-{os.getpid()}"
    if link_tmp.is_symlink() or link_tmp.exists():
        link_tmp.unlink()
    os.symlink(final.name, link_tmp)
    os.replace(link_tmp, root / "last")
    for old in _step_dirs(root)[: -max(keep_last, 1)]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def clean_partial_checkpoints(run_dir: str | Path) -> list[Path]:
    """Delete temporary directories left by a run killed while saving; returns what was removed."""
    root = Path(run_dir) / "checkpoints"
    removed = [p for p in root.glob(".tmp-*")] + [p for p in root.glob(".last-*")]
    for p in removed:
        if p.is_symlink() or p.is_file():
            p.unlink()
        else:
            shutil.rmtree(p, ignore_errors=True)
    return removed


def load_trainer_state(ckpt_dir: str | Path) -> dict[str, Any]:
    """The trainer state of a checkpoint (``weights_only``: no code is unpickled)."""
    path = Path(ckpt_dir) / "trainer_state.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{ckpt_dir} is not a training checkpoint (no trainer_state.pt)")
    return torch.load(path, map_location="cpu", weights_only=True)


def load_ema_state(ckpt_dir: str | Path) -> dict[str, torch.Tensor] | None:
    """EMA weights of a checkpoint, or ``None`` when the run had no EMA."""
    path = Path(ckpt_dir) / "ema.safetensors"
    return load_file(path) if path.is_file() else None
