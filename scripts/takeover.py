"""The takeover diagnostic: from the states a checkpoint reaches, can the demonstrator still finish?

    python scripts/takeover.py checkpoint=RUN_DIR suite=MiniHAB-SetTable episodes=20 every=20 out=DIR
    python scripts/takeover.py checkpoint=RUN_DIR suite=MiniHAB-OpenDrawer-v0 coach=true out=DIR
    python scripts/takeover.py checkpoint=RUN_DIR budget=full out=DIR   # a whole episode from each state
    python scripts/takeover.py policy=demonstrator suite=MiniHAB-Pick episodes=5 out=DIR   # sanity row

The checkpoint runs ``episodes`` held-out episodes per skill of ``split`` (``val`` by default: this
is a development diagnostic) exactly as scripts/evaluate.py runs them. Every ``every`` steps the
simulator state is saved and the demonstrator (the coaching one with ``coach=true``, DAgger's
labeller with the same option) plays from it in a twin env until the episode would end
(``budget=remaining``) or for a whole ``max_steps`` more (``budget=full``: recovering at all,
whatever time the learner had already spent). DAgger's
labels are only as good as the demonstrator's recoveries from the learner's states: a low
``takeover, failed episodes`` column means labelling more of those states teaches little.
Writes DIR/takeover.json (summary per skill, by demonstrator phase and stretch of the episode, every
probe) and DIR/takeover.md, and prints the table (mopa_rl.eval.takeover).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from mopa_rl.checkpoints import resolve
from mopa_rl.eval.protocol import episode_plan, suite_skills
from mopa_rl.eval.runner import PolicySpec
from mopa_rl.eval.takeover import (
    BUDGETS,
    run_takeovers_parallel,
    summarize_takeovers,
    takeover_table,
    write_takeovers,
)
from mopa_rl.splits import check_eval_split


@dataclass
class TakeoverConfig:
    checkpoint: str | None = None
    """A run directory (its checkpoints/last), a checkpoint directory, or one seed's run."""
    policy: str = "checkpoint"
    """checkpoint | demonstrator (the demonstrator as its own learner: every takeover of a
    successful episode should succeed; a check of the twin, not a result)."""
    suite: str = "MiniHAB-SetTable"
    """A suite, a skill group or one skill's env id."""
    split: str = "val"
    episodes: int = 20
    """Episodes per skill (one run)."""
    every: int = 20
    """Probe a takeover every this many learner steps (at 0, every, 2 every, ...)."""
    max_steps: int = 200
    coach: bool = False
    """The coaching demonstrator takes over (as DAgger's labeller with coach=true)."""
    budget: str = "remaining"
    """remaining: a takeover has the steps the learner's episode has left (can it still finish
    in time?) | full: a whole max_steps from the probed state (can it recover at all?)."""
    workers: int = 2
    ema: bool = True
    n_exec: int | None = None
    out: str = MISSING


ConfigStore.instance().store(name="takeover_schema", node=TakeoverConfig)


def _policy(cfg: TakeoverConfig) -> PolicySpec:
    if cfg.policy == "demonstrator":
        if cfg.checkpoint is not None:
            raise ValueError("policy=demonstrator takes no checkpoint=")
        return PolicySpec("demonstrator")
    if cfg.policy != "checkpoint":
        raise ValueError(f"policy must be 'checkpoint' or 'demonstrator', got {cfg.policy!r}")
    return PolicySpec("checkpoint", str(resolve(cfg.checkpoint)), cfg.ema, cfg.n_exec)


@hydra.main(version_base="1.3", config_path="../configs", config_name="takeover")
def main(dcfg: Any) -> None:
    cfg: TakeoverConfig = OmegaConf.to_object(dcfg)
    check_eval_split(cfg.split)
    if cfg.budget not in BUDGETS:
        raise ValueError(f"budget must be one of {list(BUDGETS)}, got {cfg.budget!r}")
    if cfg.every < 1 or cfg.episodes < 1:
        raise ValueError(
            f"every and episodes must be >= 1, got every={cfg.every}, episodes={cfg.episodes}"
        )
    spec = _policy(cfg)  # a bad checkpoint fails before any episode runs
    plan = episode_plan(suite_skills(cfg.suite), 1, cfg.episodes, split=cfg.split)
    episodes = run_takeovers_parallel(
        plan,
        spec,
        workers=cfg.workers,
        every=cfg.every,
        max_steps=cfg.max_steps,
        coach=cfg.coach,
        budget=cfg.budget,
    )
    meta = {
        "policy": cfg.policy,
        "checkpoint": spec.path,
        "suite": cfg.suite,
        "split": cfg.split,
        "episodes": cfg.episodes,
        "every": cfg.every,
        "max_steps": cfg.max_steps,
        "coach": cfg.coach,
        "budget": cfg.budget,
        "seeds": [e.seed for e in plan if e.skill == plan[0].skill],
    }
    path = write_takeovers(Path(cfg.out), episodes, meta)
    print("\n" + takeover_table(summarize_takeovers(episodes, horizon=cfg.max_steps)))
    print(f"[takeover] {cfg.split} split, a takeover every {cfg.every} steps; wrote {path}")


if __name__ == "__main__":
    main()
