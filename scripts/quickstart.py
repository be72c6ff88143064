"""The main job on the embedded default (what ``make quickstart`` runs), on a CPU in minutes:

1. MiniHAB demonstrations from the privileged scripted demonstrators (``scripts/make_demos.py``; by
   default the drawer skills of SetTable),
2. tiny MoPA imitation training on CPU (``scripts/train.py experiment=quickstart``),
3. evaluation with the paper's protocol, scaled down (``scripts/evaluate.py``),

then the success table and the paths of the plots and videos. Each stage is the same command a
user would type (printed before it runs). Rerunning continues: demo generation resumes, a finished
training run is kept (an unfinished one resumes), evaluation is redone.

    python scripts/quickstart.py                                   # defaults below
    python scripts/quickstart.py suite=MiniHAB-SetTable demos_per_skill=20 eval_episodes=20
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from mopa_rl.checkpoints import CHECKPOINTS, LAST, checkpoint_meta, latest_checkpoint

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class QuickstartConfig:
    suite: str = "MiniHAB-Drawer"
    """MiniHAB-Drawer (Open and Close Drawer: what a CPU learns in minutes) or any suite / env
    id, e.g. MiniHAB-SetTable (all seven skills: the loop runs, but minutes of training are far
    from enough for Pick and Place; docs/results.md)."""
    demos_per_skill: int = 20
    """Successful demonstrator episodes per skill (2 skills: 4.6 minutes measured on shared
    cores)."""
    train_steps: int = 4000
    """Optimizer steps of the tiny model (batch 32, experiment=quickstart)."""
    eval_runs: int = 1
    eval_episodes: int = 10
    """Held-out episodes per skill and run (the demonstrators play the same seeds)."""
    max_steps: int = 200
    """Evaluation episode horizon (MS-HAB's 200 control steps)."""
    videos: int = 1
    """Filmed evaluation episodes per skill."""
    workers: int = 2
    """Worker processes for demos and evaluation."""
    out: str = "quickstart_out"


ConfigStore.instance().store(name="quickstart_schema", node=QuickstartConfig)


#: In a checkout the stages run as ``python scripts/NAME.py`` from the repository root (what the
#: README shows); from an installed wheel (no pyproject.toml beside the scripts) as the console
#: commands' modules, from the caller's folder.
CHECKOUT = (ROOT / "pyproject.toml").is_file()
COMMANDS = {"make_demos.py": "mopa-demos", "train.py": "mopa-train", "evaluate.py": "mopa-evaluate"}


def _stage(title: str, args: list[str]) -> float:
    """Run one script (``args[0]`` is ``scripts/NAME.py``) as a user would; returns its wall time."""
    script, rest = Path(args[0]).name, args[1:]
    if CHECKOUT:
        cmd, head, cwd = [sys.executable, *args], ["python", args[0]], ROOT
    else:
        module = f"mopa_rl.scripts.{script.removesuffix('.py')}"
        cmd, head, cwd = [sys.executable, "-m", module, *rest], [COMMANDS[script]], None
    shown = " ".join([*head, *[a if " " not in a else repr(a) for a in rest]])
    print(f"\n[quickstart] {title}\n[quickstart] $ {shown}", flush=True)
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if proc.returncode != 0:
        raise SystemExit(f"[quickstart] stage failed ({proc.returncode}): {shown}")
    return time.perf_counter() - t


def _train_done(run: Path, steps: int) -> bool:
    last = latest_checkpoint(run)
    return last is not None and checkpoint_meta(last).get("step") == steps


@hydra.main(version_base="1.3", config_path="../configs", config_name="quickstart")
def main(dcfg: Any) -> None:
    cfg: QuickstartConfig = OmegaConf.to_object(dcfg)
    out = Path(cfg.out).resolve()
    demos, run, evals = out / "demos", out / "run", out / "eval"
    times: dict[str, float] = {}
    times["demos"] = _stage(
        f"1/3 demonstrations: {cfg.demos_per_skill} per skill of {cfg.suite}",
        [
            "scripts/make_demos.py",
            f"suite={cfg.suite}",
            f"episodes_per_skill={cfg.demos_per_skill}",
            "seed=0",
            f"out={demos}",
            f"workers={cfg.workers}",
        ],
    )
    train_args = [
        "scripts/train.py",
        "experiment=quickstart",
        f"suite={cfg.suite}",
        f"data.dir={demos}",
        f"data.cache_dir={out / 'cache'}",
        f"train.steps={cfg.train_steps}",
        f"out={run}",
    ]
    if _train_done(run, cfg.train_steps):
        print(
            f"\n[quickstart] 2/3 training: {run} already holds the finished {cfg.train_steps}-step run"
        )
        times["train"] = 0.0
    else:
        resume = ["resume=true"] if latest_checkpoint(run) is not None else []
        times["train"] = _stage(
            f"2/3 tiny MoPA imitation training, {cfg.train_steps} steps on CPU", train_args + resume
        )
    times["eval"] = _stage(
        f"3/3 evaluation: {cfg.eval_runs} run(s) x {cfg.eval_episodes} held-out episodes per skill, "
        "the trained policy and the demonstrators on the same seeds",
        [
            "scripts/evaluate.py",
            f"checkpoint={run}",
            f"suite={cfg.suite}",
            f"runs={cfg.eval_runs}",
            f"episodes={cfg.eval_episodes}",
            f"workers={cfg.workers}",
            f"max_steps={cfg.max_steps}",
            f"videos={cfg.videos}",
            "with_demonstrator=true",
            f"out={evals}",
        ],
    )
    print("\n[quickstart] done in " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in times.items()))
    print(f"[quickstart] success table: {evals / 'results.md'}")
    print((evals / "results.md").read_text())
    print(
        f"[quickstart] bar chart (trained policy beside the demonstrators): {evals / 'success.png'}"
    )
    print(f"[quickstart] where episodes fail: {evals / 'breakdown.png'}")
    print(f"[quickstart] training-loss curve: {run / 'loss.png'}")
    print(f"[quickstart] videos (head | hand | third person): {evals / 'videos'}")
    print(f"[quickstart] checkpoint: {run / CHECKPOINTS / LAST}; training log: {run / 'logs'}")


if __name__ == "__main__":
    main()
