"""One recipe trained with several training seeds: the seed set behind every reported row.

Why: the spread between two training seeds of one recipe is as large as many effects we measure
(the Pick pair gave 60/94% with ``train.seed=0`` and 52/92% with ``train.seed=1``), so a row
rests on several seeds and its spread. ``scripts/train.py 'seeds=[0,1,2]' jobs=2 out=ROOT``
trains the same config once per seed into ``ROOT/seed_<k>`` (:func:`mopa_rl.checkpoints.seed_run_dir`)
and writes ``ROOT/seeds.json`` first, so ``scripts/evaluate.py checkpoint=ROOT`` can evaluate
every seed on the same episodes.

Each seed trains in a fresh process (``spawn``), ``jobs`` at a time: side by side the runs must
not share torch's thread pool (oversubscribing two cores is about 10x slower), so
``train.threads=0`` becomes ``cores // jobs`` threads each, and each run's output goes to
``ROOT/seed_<k>/train.log``. A run is exactly what ``scripts/train.py train.seed=k out=ROOT/seed_k``
would do, resume included: a killed seed set continues with the same command and
``resume=true`` (finished seeds train no further steps).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from mopa_rl.checkpoints import latest_checkpoint, seed_run_dir, seed_runs, write_seed_set

from .config import TrainConfig

__all__ = ["TRAIN_LOG", "SeedRun", "check_seeds", "train_seeds"]

TRAIN_LOG = "train.log"  #: ROOT/seed_<k>/<this>: that seed's training output


@dataclass(frozen=True)
class SeedRun:
    """How one seed's training ended (``exitcode`` 0: finished)."""

    seed: int
    run_dir: Path
    exitcode: int
    seconds: float

    @property
    def log(self) -> Path:
        return self.run_dir / TRAIN_LOG


def check_seeds(seeds: list[int], jobs: int) -> list[int]:
    """``seeds`` as distinct non-negative ints, and ``jobs >= 1``; else a ValueError naming them."""
    bad = [s for s in seeds if not isinstance(s, int) or isinstance(s, bool) or s < 0]
    if bad or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds= must be distinct integers >= 0, got {list(seeds)}")
    if not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs= must be an integer >= 1, got {jobs!r}")
    return [int(s) for s in seeds]


def _seed_config(base: dict[str, Any], seed: int, root: Path, threads: int, progress: bool) -> dict:
    cfg = OmegaConf.create(base)
    cfg.seeds, cfg.jobs = [], 1
    cfg.train.seed = seed
    cfg.out = str(seed_run_dir(root, seed))
    cfg.train.threads = threads
    cfg.train.progress = progress and cfg.train.progress
    return OmegaConf.to_container(cfg, resolve=True)


def _train_one(container: dict[str, Any], log: str) -> None:
    """A child process: one seed's training, its output into ``log``."""
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", buffering=1) as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        sys.stdout = sys.stderr = f
        from .loop import train  # the child imports the trainer; the launcher does not need it

        cfg = OmegaConf.merge(OmegaConf.structured(TrainConfig), container)
        result = train(cfg)
        print(f"[train] seed {cfg.train.seed}: {result.steps} steps, {result.last_checkpoint}")


def train_seeds(cfg: TrainConfig | Any) -> list[SeedRun]:
    """Train ``cfg`` once per ``cfg.seeds`` into ``cfg.out/seed_<k>``, ``cfg.jobs`` at a time.

    Returns every seed's :class:`SeedRun`; a failed seed does not stop the others.

    Raises:
        FileExistsError: a seed already has a run and ``resume`` is false, or ``out`` holds a
            single run (before anything starts).
        RuntimeError: after all seeds ended, if any failed (naming each and its log).
    """
    seeds = check_seeds(list(cfg.seeds), int(cfg.jobs))
    if not seeds:
        raise ValueError("train_seeds needs seeds=[...] (one run: scripts/train.py without seeds)")
    root = Path(cfg.out)
    if latest_checkpoint(root) is not None:
        raise FileExistsError(f"{root} holds a single training run; a seed set needs its own out=")
    known = seed_runs(root) or {}
    for seed in seeds:
        if not cfg.resume and latest_checkpoint(seed_run_dir(root, seed)) is not None:
            raise FileExistsError(
                f"{seed_run_dir(root, seed)} already holds a run; pass resume=true to continue "
                "the seed set or choose another out="
            )
    jobs = min(int(cfg.jobs), len(seeds))
    threads = int(cfg.train.threads) or max(1, (os.cpu_count() or 1) // jobs)
    base = OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)
    write_seed_set(root, sorted(set(known) | set(seeds)), {"config": _recipe(base)})
    ctx = mp.get_context("spawn")
    pending = list(seeds)
    running: dict[int, tuple[Any, float]] = {}
    done: list[SeedRun] = []
    while pending or running:
        while pending and len(running) < jobs:
            seed = pending.pop(0)
            child = _seed_config(base, seed, root, threads, progress=jobs == 1)
            log = seed_run_dir(root, seed) / TRAIN_LOG
            proc = ctx.Process(target=_train_one, args=(child, str(log)), name=f"seed_{seed}")
            proc.start()
            print(f"[train] seed {seed}: started ({threads} threads), log {log}", flush=True)
            running[seed] = (proc, time.perf_counter())
        for seed, (proc, t0) in list(running.items()):
            if proc.exitcode is None:
                continue
            proc.join()
            run = SeedRun(seed, seed_run_dir(root, seed), proc.exitcode, time.perf_counter() - t0)
            state = "finished" if run.exitcode == 0 else f"FAILED (exit {run.exitcode})"
            print(f"[train] seed {seed}: {state} in {run.seconds / 60:.1f} min", flush=True)
            done.append(run)
            del running[seed]
        time.sleep(0.2)
    failed = [r for r in done if r.exitcode != 0]
    if failed:
        raise RuntimeError(
            "training failed for "
            + ", ".join(f"seed {r.seed} (exit {r.exitcode}, see {r.log})" for r in failed)
        )
    return sorted(done, key=lambda r: r.seed)


def _recipe(container: dict[str, Any]) -> dict[str, Any]:
    """The config every seed shares (the seed, out, seeds and jobs removed)."""
    out = {k: v for k, v in container.items() if k not in ("seeds", "jobs", "out")}
    out["train"] = {k: v for k, v in out["train"].items() if k != "seed"}
    return out
