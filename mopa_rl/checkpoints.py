"""Runs and checkpoints: the folder layout, finding a checkpoint, loading a trained policy.

The one module that knows where things are. A training run (``scripts/train.py out=RUN``) is::

    RUN/
      checkpoints/
        step_00008000/           a checkpoint: a policy folder plus training state
          config.json            policy config + embodiment        (models/checkpoint.py)
          model.safetensors      every weight and buffer, normalizers included
          backbone_config.json   MoPA only: the Qwen3-VL config
          tokenizer/             MoPA only: tokenizer files
          ema.safetensors        the EMA weights (+ "n_averaged"), when EMA was on
          trainer_state.pt       optimizer, scheduler, sampler and RNG states (weights_only)
          meta.json              step, time, world size and the run's resolved config
        last -> step_00008000    replaced atomically after each save
      logs/  loss.png  config.json

A *seed set* (``scripts/train.py 'seeds=[0,1,2]' out=ROOT``: one recipe trained with several
``train.seed`` values) is ``ROOT/seeds.json`` (the seeds and each one's run folder) and one run
folder per seed, ``ROOT/seed_<k>/``, laid out as above; :func:`seed_runs` reads it.

A DAgger run (``scripts/dagger.py out=OUT``) adds ``OUT/iter_<k>/checkpoint/`` (a kept copy) and
``OUT/best``, a link to the best iteration's copy. A *policy folder* (``FlowPolicy.save``) is a
checkpoint without the training files.

:func:`resolve` turns what a user passes (``checkpoint=``) into a checkpoint or policy folder;
:func:`load_trained_policy` loads it, EMA weights by default. Writing checkpoints is
:mod:`mopa_rl.train.checkpoint`'s job (atomic saves, rotation); it uses the names defined here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file

from mopa_rl.models.checkpoint import POLICY_CONFIG, WEIGHTS
from mopa_rl.models.factory import load_policy
from mopa_rl.models.flow_policy import FlowPolicy

__all__ = [
    "BEST_LINK",
    "CHECKPOINTS",
    "EMA_WEIGHTS",
    "KEPT_CHECKPOINT",
    "LAST",
    "META",
    "POLICY_CONFIG",
    "RUN_CONFIG",
    "SEED_PREFIX",
    "SEED_SET",
    "STEP_PREFIX",
    "TRAINER_STATE",
    "WEIGHTS",
    "checkpoint_meta",
    "checkpoints_dir",
    "is_policy_dir",
    "latest_checkpoint",
    "load_ema_state",
    "load_trained_policy",
    "resolve",
    "run_config",
    "seed_run_dir",
    "seed_runs",
    "step_dir",
    "write_seed_set",
]

CHECKPOINTS = "checkpoints"  #: RUN/<this>/ holds the step folders and ``last``
LAST = "last"  #: RUN/checkpoints/<this>: a symlink to the newest complete checkpoint
STEP_PREFIX = "step_"  #: RUN/checkpoints/step_<8-digit step>
EMA_WEIGHTS = "ema.safetensors"
TRAINER_STATE = "trainer_state.pt"
META = "meta.json"
#: a key of ``ema.safetensors`` that is the update count, not a weight
EMA_COUNT_KEY = "n_averaged"
RUN_CONFIG = "config.json"  #: RUN/<this>: the run's resolved training config (beside checkpoints/)
BEST_LINK = "best"  #: DAgger's OUT/<this>: a symlink to the best iteration's kept checkpoint
KEPT_CHECKPOINT = "checkpoint"  #: DAgger's OUT/iter_<k>/<this>: a kept copy of a checkpoint
SEED_SET = "seeds.json"  #: ROOT/<this>: a seed set's manifest (seeds -> run folders)
SEED_PREFIX = "seed_"  #: ROOT/seed_<k>: the run of training seed k
#: version of the seed-set manifest's layout (written into it, checked when read)
SEED_SET_VERSION = 1


def checkpoints_dir(run_dir: str | Path) -> Path:
    """``RUN/checkpoints``."""
    return Path(run_dir) / CHECKPOINTS


def step_dir(run_dir: str | Path, step: int) -> Path:
    """``RUN/checkpoints/step_<step:08d>``."""
    return checkpoints_dir(run_dir) / f"{STEP_PREFIX}{step:08d}"


def seed_run_dir(root: str | Path, seed: int) -> Path:
    """``ROOT/seed_<seed>``: where a seed set keeps the run of training seed ``seed``."""
    return Path(root) / f"{SEED_PREFIX}{int(seed)}"


def write_seed_set(root: str | Path, seeds: list[int], extra: dict[str, Any] | None = None) -> Path:
    """Write ``ROOT/seeds.json`` atomically (``extra``: what else to record, e.g. the command)."""
    path = Path(root) / SEED_SET
    body = {
        "layout_version": SEED_SET_VERSION,
        "seeds": [int(s) for s in seeds],
        "runs": {str(s): seed_run_dir(".", s).name for s in seeds},
        **dict(extra or {}),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(body, indent=1))
    tmp.replace(path)
    return path


def seed_runs(path: str | Path) -> dict[int, Path] | None:
    """``{training seed: run folder}`` of the seed set at ``path``, or None when ``path`` is no
    seed set (no ``seeds.json``).

    Raises:
        ValueError: a malformed manifest or a newer layout (the message names the file).
    """
    manifest = Path(path) / SEED_SET
    if not manifest.is_file():
        return None
    try:
        body = json.loads(manifest.read_text())
        version = int(body.get("layout_version", 1))
        runs = {int(k): Path(path) / str(v) for k, v in body["runs"].items()}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as err:
        raise ValueError(
            f"{manifest}: expected {{'seeds': [...], 'runs': {{seed: folder}}}} ({err})"
        ) from err
    if version > SEED_SET_VERSION:
        raise ValueError(
            f"{manifest}: layout version {version} is newer than this code's ({SEED_SET_VERSION})"
        )
    if not runs:
        raise ValueError(f"{manifest}: no seeds")
    return dict(sorted(runs.items()))


def is_policy_dir(path: str | Path) -> bool:
    """Whether ``path`` holds a loadable policy (``config.json`` + ``model.safetensors``): a
    checkpoint, a kept DAgger copy or a folder written by ``FlowPolicy.save``."""
    p = Path(path)
    return (p / POLICY_CONFIG).is_file() and (p / WEIGHTS).is_file()


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The folder ``RUN/checkpoints/last`` resolves to, or ``None`` when the run has none.

    Raises:
        FileNotFoundError: ``last`` points at something that is not a complete checkpoint.
    """
    last = checkpoints_dir(run_dir) / LAST
    if last.is_symlink() or last.exists():
        target = last.resolve()
        if (target / TRAINER_STATE).is_file():
            return target
        raise FileNotFoundError(f"{last} points to {target}, which is not a complete checkpoint")
    return None


def resolve(path: str | Path | None) -> Path:
    """The checkpoint (or policy) folder that ``checkpoint=path`` means, symlinks followed.

    Accepted: a checkpoint folder, ``RUN/checkpoints/last``, ``OUT/best`` or a policy folder (used
    as given), or a training run folder (its ``checkpoints/last``).

    Raises:
        ValueError: no path given.
        FileNotFoundError: the path is missing, or is neither a policy folder nor a run with
            checkpoints (the message names the path and both expectations).
    """
    if path is None or str(path) == "":
        raise ValueError("checkpoint=... is required: a training run or a checkpoint directory")
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"checkpoint={str(path)!r} does not exist")
    if is_policy_dir(p):
        return p.resolve()
    if seed_runs(p) is not None:
        raise FileNotFoundError(
            f"checkpoint={str(path)!r} is a seed set ({SEED_SET}): name one seed's run "
            f"({seed_run_dir(p, next(iter(seed_runs(p) or {0: None})))}), or pass the set to "
            "scripts/evaluate.py, which evaluates every seed"
        )
    last = latest_checkpoint(p) if p.is_dir() else None
    if last is None:
        raise FileNotFoundError(
            f"checkpoint={str(path)!r}: neither a checkpoint folder ({POLICY_CONFIG} + {WEIGHTS}) "
            f"nor a training run with {CHECKPOINTS}/{LAST}"
        )
    return last


def checkpoint_meta(ckpt: str | Path) -> dict[str, Any]:
    """A checkpoint's ``meta.json`` (step, time, the run's resolved config).

    Raises:
        FileNotFoundError: a policy folder without training metadata.
    """
    meta = Path(ckpt) / META
    if not meta.is_file():
        raise FileNotFoundError(
            f"{ckpt} has no {META}: not a training checkpoint (scripts/train.py)"
        )
    return json.loads(meta.read_text())


def run_config(ckpt: str | Path) -> dict[str, Any]:
    """The resolved training config a checkpoint was written with (``meta.json``'s ``config``).

    Raises:
        KeyError: the metadata has no ``config`` entry (not written by ``scripts/train.py``).
    """
    meta = checkpoint_meta(ckpt)
    if "config" not in meta:
        raise KeyError(f"{Path(ckpt) / META}: no 'config' entry (not a scripts/train.py run?)")
    return meta["config"]


def load_ema_state(ckpt: str | Path) -> dict[str, torch.Tensor] | None:
    """A checkpoint's EMA file as saved (weights plus ``n_averaged``), or ``None`` without EMA."""
    path = Path(ckpt) / EMA_WEIGHTS
    return load_file(path) if path.is_file() else None


def load_trained_policy(
    path: str | Path,
    *,
    ema: bool = True,
    device: torch.device | str | None = None,
    expected: type[FlowPolicy] | None = None,
) -> FlowPolicy:
    """The policy that ``checkpoint=path`` means (see :func:`resolve`), in eval mode.

    Args:
        path: a run, checkpoint, ``last``, ``best`` or policy folder.
        ema: load the checkpoint's EMA weights when it has them (evaluation's default); a folder
            without ``ema.safetensors`` gives its raw weights either way.
        device: where to put the policy.
        expected: a policy class the checkpoint must hold (``TypeError`` otherwise).
    """
    ckpt = resolve(path)
    policy = load_policy(ckpt, device=device, expected=expected)
    averaged = load_ema_state(ckpt) if ema else None
    if averaged is not None:
        weights = {k: v for k, v in averaged.items() if k != EMA_COUNT_KEY}
        policy.load_state_dict(weights, strict=True)  # load_state_dict keeps the device
    return policy.eval()


FlowPolicy.folder_loader = load_trained_policy  # what FlowPolicy.from_pretrained opens folders with
