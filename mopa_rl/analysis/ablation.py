"""The ablation runner: every variant trained and evaluated with the same data, seeds and budget.

Each variant runs the project's own entry points in subprocesses (a crash, a leak or a CUDA error
in one variant cannot touch the next)::

    python scripts/train.py experiment=E suite=S data.dir=D train.steps=N data.batch_size=B \\
        train.seed=SEED data.seed=SEED out=OUT/<variant>/train +model/variant=<variant> ...
    python scripts/evaluate.py checkpoint=OUT/<variant>/train suite=S runs=R episodes=E \\
        workers=W max_steps=M out=OUT/<variant>/eval

``OUT/<variant>/status.json`` records the state (``running``, ``done``, ``failed``), the settings
and the stage times; ``train.log`` / ``eval.log`` beside it hold each subprocess's output. A rerun
skips variants that are ``done`` with the same settings (and refuses to mix in results obtained
with other settings), resumes an unfinished training run (``resume=true``) and redoes an
unfinished evaluation, which is written to ``eval.tmp`` and renamed to ``eval`` only once
complete. A failed variant is reported and the others go on.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mopa_rl.checkpoints import RUN_CONFIG, checkpoint_meta, latest_checkpoint

from .io import write_json, write_text

__all__ = [
    "AblationSettings",
    "VariantOutcome",
    "available_variants",
    "check_variants",
    "eval_command",
    "retarget_paths",
    "run_variant",
    "train_command",
    "variant_metrics",
]


@dataclass(frozen=True)
class AblationSettings:
    """What every variant shares (recorded with each result; a rerun must match it)."""

    suite: str
    data_dir: str
    experiment: str = "quickstart"
    steps: int | None = None
    """null: the experiment preset's."""
    batch_size: int | None = None
    """null: the experiment preset's."""
    seed: int = 0
    eval_runs: int = 1
    eval_episodes: int = 2
    eval_max_steps: int = 200
    cache_dir: str | None = None
    train_overrides: tuple[str, ...] = ()
    eval_overrides: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["train_overrides"], d["eval_overrides"] = (
            list(self.train_overrides),
            list(self.eval_overrides),
        )
        return d


def available_variants(config_dir: str | Path) -> list[str]:
    """Variant names: the files of ``configs/model/variant/``."""
    return sorted(p.stem for p in (Path(config_dir) / "model" / "variant").glob("*.yaml"))


def check_variants(variants: Sequence[str], available: Sequence[str]) -> None:
    """Raise ``ValueError`` naming ``variants`` and the unknown or repeated names."""
    if not variants:
        raise ValueError("variants=[] is empty: name at least one of " + ", ".join(available))
    unknown = [v for v in variants if v not in available]
    if unknown:
        raise ValueError(
            f"variants: unknown variant(s) {unknown}; known (configs/model/variant/): {list(available)}"
        )
    repeated = sorted({v for v in variants if list(variants).count(v) > 1})
    if repeated:
        raise ValueError(f"variants: {repeated} listed more than once")


def _has_key(overrides: Sequence[str], key: str) -> bool:
    return any(o.lstrip("+~").split("=", 1)[0] == key for o in overrides)


def train_command(
    s: AblationSettings, variant: str, run_dir: Path, scripts: Path, resume: bool
) -> list[str]:
    """``scripts/train.py`` for one variant (the same data, seeds and budget as the others)."""
    cmd = [
        sys.executable,
        str(scripts / "train.py"),
        f"experiment={s.experiment}",
        f"suite={s.suite}",
        f"data.dir={s.data_dir}",
        f"train.seed={s.seed}",
        f"data.seed={s.seed}",
        f"out={run_dir}",
        f"+model/variant={variant}",
    ]
    cmd += [f"train.steps={s.steps}"] if s.steps is not None else []
    cmd += [f"data.batch_size={s.batch_size}"] if s.batch_size is not None else []
    cmd += [f"data.cache_dir={s.cache_dir}"] if s.cache_dir is not None else []
    # The output goes to a log file: a progress bar would only fill it with carriage returns.
    cmd += [] if _has_key(s.train_overrides, "train.progress") else ["train.progress=false"]
    return cmd + list(s.train_overrides) + (["resume=true"] if resume else [])


def eval_command(
    s: AblationSettings, run_dir: Path, eval_dir: Path, scripts: Path, workers: int
) -> list[str]:
    """``scripts/evaluate.py`` on the variant's last checkpoint."""
    return [
        sys.executable,
        str(scripts / "evaluate.py"),
        f"checkpoint={run_dir}",
        f"suite={s.suite}",
        f"runs={s.eval_runs}",
        f"episodes={s.eval_episodes}",
        f"workers={workers}",
        f"max_steps={s.eval_max_steps}",
        f"out={eval_dir}",
        *s.eval_overrides,
    ]


@dataclass
class VariantOutcome:
    """One variant's state after :func:`run_variant`."""

    variant: str
    status: str
    """done | failed | skipped (done earlier with the same settings)."""
    dir: Path
    times: dict[str, float] = field(default_factory=dict)
    error: str | None = None


def _train_finished(run_dir: Path) -> bool | None:
    """True: the last checkpoint is the run's final step; False: unfinished; None: no checkpoint."""
    try:
        last = latest_checkpoint(run_dir)
    except FileNotFoundError:
        # A dangling checkpoints/last: the training stage meets it and fails for this variant
        # alone (reported with its log), rather than the whole sweep failing here.
        return None
    if last is None:
        return None
    info = checkpoint_meta(last)
    return info["step"] >= info["config"]["train"]["steps"]


def _run_stage(cmd: list[str], log: Path) -> tuple[int, float]:
    """Run ``cmd``, its stdout and stderr going to ``log``; returns (exit status, seconds)."""
    t0 = time.perf_counter()
    with open(log, "w") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        proc = subprocess.run(
            cmd, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"}
        )
    return proc.returncode, time.perf_counter() - t0


def _tail(log: Path, lines: int = 15) -> str:
    return "\n".join(log.read_text(errors="replace").splitlines()[-lines:])


def _check_settings(status: dict[str, Any], settings: dict[str, Any], vdir: Path) -> None:
    """Refuse to continue or reuse a variant obtained with other settings."""
    old = status.get("settings", {})
    diff = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
    if diff:
        changes = ", ".join(f"{k}: {old.get(k)!r} -> {settings.get(k)!r}" for k in diff)
        raise ValueError(
            f"{vdir} was run with other settings ({changes}); the table would compare unequal "
            "budgets. Use another out=, or delete that folder to redo the variant."
        )


def retarget_paths(tmp: Path, final: Path) -> None:
    """Point the paths ``scripts/evaluate.py`` wrote inside ``tmp`` (video files in
    ``episodes.jsonl`` and the reports) at ``final``, where ``tmp`` is about to be renamed."""
    old, new = json.dumps(str(tmp))[1:-1], json.dumps(str(final))[1:-1]
    for f in tmp.iterdir():
        if f.is_file() and f.suffix in (".json", ".jsonl", ".md", ".csv"):
            text = f.read_text()
            if old in text:
                write_text(f, text.replace(old, new))


def run_variant(
    settings: AblationSettings, variant: str, out: Path, scripts: Path, workers: int = 1
) -> VariantOutcome:
    """Train and evaluate ``variant`` into ``out/<variant>/{train,eval}`` (resumable)."""
    vdir = out / variant
    status_file = vdir / "status.json"
    wanted = settings.to_dict()
    run_dir, eval_dir = vdir / "train", vdir / "eval"
    finished = _train_finished(run_dir)
    times: dict[str, float] = {}
    if status_file.is_file():
        old = json.loads(status_file.read_text())
        done = old["status"] == "done" and (eval_dir / "results.json").is_file()
        if done or finished is not None:  # results or a checkpoint a rerun would build on
            _check_settings(old, wanted, vdir)
        if done:
            return VariantOutcome(variant, "skipped", vdir, old.get("times", {}))
        times = dict(old.get("times", {})) if finished else {}  # keep the finished training's
    vdir.mkdir(parents=True, exist_ok=True)
    status = {"variant": variant, "status": "running", "settings": wanted, "times": times}
    write_json(status_file, status)

    def fail(stage: str, rc: int, log: Path) -> VariantOutcome:
        error = f"{stage} failed (exit {rc}); log {log}:\n{_tail(log)}"
        write_json(status_file, {**status, "status": "failed", "stage": stage, "error": error})
        return VariantOutcome(variant, "failed", vdir, status["times"], error)

    if not finished:
        cmd = train_command(settings, variant, run_dir, scripts, resume=finished is False)
        rc, status["times"]["train_s"] = _run_stage(cmd, vdir / "train.log")
        if rc != 0:
            return fail("train", rc, vdir / "train.log")
    tmp = vdir / "eval.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    rc, status["times"]["eval_s"] = _run_stage(
        eval_command(settings, run_dir, tmp, scripts, workers), vdir / "eval.log"
    )
    if rc != 0:
        return fail("eval", rc, vdir / "eval.log")
    retarget_paths(tmp, eval_dir)
    shutil.rmtree(eval_dir, ignore_errors=True)
    os.replace(tmp, eval_dir)
    write_json(status_file, {**status, "status": "done"})
    return VariantOutcome(variant, "done", vdir, status["times"])


def variant_metrics(vdir: Path) -> dict[str, Any]:
    """Average success (%), mean return and their per-skill values from ``vdir/eval``, plus the
    effective training budget from ``vdir/train/config.json``.

    The mean return is, like the success rate, the macro-average over skills of the per-skill mean
    over every evaluated episode (``episodes.jsonl``: ``ret``).
    """
    results = json.loads((vdir / "eval" / "results.json").read_text())
    returns: dict[str, list[float]] = {}
    for line in (vdir / "eval" / "episodes.jsonl").read_text().splitlines():
        if line:
            e = json.loads(line)
            returns.setdefault(e["skill"], []).append(float(e["ret"]))
    per_skill_return = {k: sum(v) / len(v) for k, v in returns.items()}
    cfg = json.loads((vdir / "train" / RUN_CONFIG).read_text())
    return {
        "success": float(results["mean"]),
        "mean_return": sum(per_skill_return.values()) / len(per_skill_return),
        "skills": {
            k: {"success": v["mean"], "success_std": v["std"], "mean_return": per_skill_return[k]}
            for k, v in results["skills"].items()
        },
        "episodes": sum(len(v) for v in returns.values()),
        "train": {
            "steps": cfg["train"]["steps"],
            "batch_size": cfg["data"]["batch_size"],
            "seed": cfg["train"]["seed"],
            "variant": cfg["model"]["variant"],
            "queries_per_bank": cfg["model"]["queries_per_bank"],
        },
    }
