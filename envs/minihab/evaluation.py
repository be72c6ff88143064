"""Roll out the MiniHAB demonstrators on given seeds and count successes (benchmark, tests,
reference rows)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from ..factory import make_env
from .demonstrators import make_demonstrator

__all__ = ["DemonstratorStats", "run_demonstrator"]


@dataclass
class DemonstratorStats:
    """Outcome of demonstrator episodes on one skill."""

    env_id: str
    seeds: list[int]
    successes: list[bool]
    steps: list[int]
    seconds: float
    failed_seeds: list[int] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return sum(self.successes) / max(len(self.successes), 1)

    @property
    def mean_steps(self) -> float:
        return sum(self.steps) / max(len(self.steps), 1)

    def to_dict(self) -> dict:
        return {
            "env_id": self.env_id,
            "episodes": len(self.seeds),
            "success_rate": self.success_rate,
            "mean_steps": self.mean_steps,
            "seconds": self.seconds,
            "failed_seeds": self.failed_seeds,
        }


def run_demonstrator(
    env_id: str, seeds: Sequence[int], obs_mode: str = "state"
) -> DemonstratorStats:
    """One demonstrator episode per seed (``reset(seed=s)``, at most the task's 200 steps)."""
    env = make_env(env_id, obs_mode=obs_mode, sim_backend="cpu")
    demonstrator = make_demonstrator(env)
    successes, steps, failed = [], [], []
    t0 = time.perf_counter()
    try:
        for seed in seeds:
            td = env.reset(seed=int(seed))
            n = 0
            while True:
                td = env.step(demonstrator(td))["next"]
                n += 1
                if bool(td["done"][0, 0]):
                    break
            ok = bool(td["success"][0, 0])
            successes.append(ok)
            steps.append(n)
            if not ok:
                failed.append(int(seed))
    finally:
        env.close()
    return DemonstratorStats(
        env_id, [int(s) for s in seeds], successes, steps, time.perf_counter() - t0, failed
    )
