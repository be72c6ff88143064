"""Online collection benchmark: frames/s with MoPA in the loop for 1..N worker processes, and the
share of collection time spent in policy inference.

    python scripts/bench_online.py                                  # tiny MoPA (random init), RGB
    python scripts/bench_online.py checkpoint=runs/tiny workers=[1,2] frames=600
    python scripts/bench_online.py suite=MiniHAB-SetTable workers=[2,7] frames=1400   # all skills
    python scripts/bench_online.py suite=MiniHAB-SetTable workers=[2,7] obs_mode=state beta=1

(1) ``MultiSyncCollector`` (``mopa_rl.online.make_collector``) with the mixture policy at beta=0
(the learner acts every step: 2 of 4 actions, then replan), each worker one CPU simulation of
``skill`` with the expert labeller; frames/s after one warm-up batch. With ``suite``: one env slot
per skill of the suite, dealt to ``workers`` worker processes (a worker with several cycles
through them episode by episode), so ``workers=[2,7]`` compares 2 cycling workers with one per
skill. (2) Single skill only: the same policy in an in-process ``Collector``, with the learner's
forward timed: inference share = time inside the policy / wall time. Prints a markdown table and
writes it (plus JSON) to ``out``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf


@dataclass
class BenchOnlineConfig:
    skill: str = "MiniHAB-PickApple-v0"
    suite: str | None = None
    """A suite (MiniHAB-SetTable): every skill in one collector, one slot each, instead of
    ``skill``; ``workers`` then counts worker processes sharing the slots."""
    obs_mode: str = "rgb"
    """rgb | state (state has no camera images for MoPA: use beta=1)."""
    beta: float = 0.0
    """The expert's share of the mixture (1: the expert acts, MoPA is never called)."""
    checkpoint: str | None = None
    """MoPA checkpoint or run folder (null: the tiny preset at random init)."""
    workers: list[int] = field(default_factory=lambda: [1, 2])
    frames: int = 400
    """Frames timed per measurement (after a warm-up batch)."""
    max_steps: int = 50
    """Episode length (short episodes keep the batches small)."""
    out: str = "bench_out/online"


ConfigStore.instance().store(name="bench_online_schema", node=BenchOnlineConfig)


def _policy(cfg: BenchOnlineConfig) -> Any:
    import torch

    from mopa_rl.models import MoPAPolicy, make_chunk_executor, make_policy
    from mopa_rl.models.config import PolicyConfig
    from mopa_rl.train.checkpoint import resolve_checkpoint

    torch.manual_seed(0)
    if cfg.checkpoint is None:
        policy = make_policy(PolicyConfig())
    else:
        policy = MoPAPolicy.load(resolve_checkpoint(cfg.checkpoint), device="cpu")
    return make_chunk_executor(policy.eval())


class _Timed:
    """Wraps a module's forward and sums the seconds spent in it."""

    def __init__(self, module: Any) -> None:
        self.seconds, self._forward = 0.0, module.forward

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = time.perf_counter()
            try:
                return self._forward(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t

        module.forward = timed


def _frames_per_s(collector: Any, frames: int) -> tuple[float, int]:
    from mopa_rl.online.collection import split_trajectories

    batches = iter(collector)
    next(batches)  # warm-up: worker start, first episodes, first policy calls
    t0, n = time.perf_counter(), 0
    while n < frames:
        n += sum(t.length for t in split_trajectories(next(batches)))
    return n / (time.perf_counter() - t0), n


def _measure(cfg: BenchOnlineConfig) -> list[dict[str, Any]]:
    from mopa_rl.envs.minihab import suite_skills
    from mopa_rl.online.collection import make_collector
    from mopa_rl.online.mixture import MixturePolicy

    skills = list(suite_skills(cfg.suite)) if cfg.suite else [cfg.skill]
    rows = []
    for workers in cfg.workers:
        policy = MixturePolicy(_policy(cfg), beta=cfg.beta)
        collector = make_collector(
            skills,
            policy,
            episodes=workers,
            # One slot per skill of a suite; for one skill, one slot per worker.
            workers_per_skill=1 if cfg.suite else workers,
            workers=workers,
            obs_mode=cfg.obs_mode,
            max_steps=cfg.max_steps,
        )
        try:
            fps, n = _frames_per_s(collector, cfg.frames)
        finally:
            collector.shutdown()
        rows.append(
            {"collector": "MultiSyncCollector", "workers": workers, "frames": n, "fps": fps}
        )
        print(f"[bench_online] {workers} worker(s): {fps:.1f} frames/s", flush=True)
    if cfg.suite is None:
        rows.append(_in_process(cfg))
    return rows


def _in_process(cfg: BenchOnlineConfig) -> dict[str, Any]:
    from mopa_rl.online.collection import make_collector
    from mopa_rl.online.mixture import MixturePolicy

    learner = _policy(cfg)
    timer = _Timed(learner)
    collector = make_collector(
        [cfg.skill],
        MixturePolicy(learner, beta=cfg.beta),
        episodes=1,
        kind="single",
        obs_mode=cfg.obs_mode,
        max_steps=cfg.max_steps,
    )
    try:
        t0 = time.perf_counter()
        fps, n = _frames_per_s(collector, cfg.frames)
        share = timer.seconds / (time.perf_counter() - t0)
    finally:
        collector.shutdown()
    print(
        f"[bench_online] in-process: {fps:.1f} frames/s, inference {100 * share:.0f}%", flush=True
    )
    return {
        "collector": "Collector (in-process)",
        "workers": 0,
        "frames": n,
        "fps": fps,
        "inference_share": share,
    }


@hydra.main(version_base="1.3", config_path="../configs", config_name="bench_online")
def main(cfg: Any) -> None:
    from mopa_rl.online.collection import usable_cpus

    bench: BenchOnlineConfig = OmegaConf.to_object(cfg)
    out = Path(bench.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = _measure(bench)
    base_workers = min(bench.workers)
    base = next((r["fps"] for r in rows if r["workers"] == base_workers), None)
    acting = (
        "the expert" if bench.beta >= 1 else f"MoPA ({bench.checkpoint or 'tiny, random init'})"
    )
    where = f"{bench.suite} (one slot per skill)" if bench.suite else bench.skill
    lines = [
        f"{acting} acting (beta={bench.beta}), {where}, {bench.obs_mode}, CPU "
        f"({usable_cpus()} usable cores):",
        "",
        f"| collector | workers | frames/s | vs {base_workers} worker(s) | inference share |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        scale = f"{r['fps'] / base:.2f}x" if base and r["workers"] else ""
        share = f"{100 * r['inference_share']:.0f}%" if "inference_share" in r else ""
        lines.append(
            f"| {r['collector']} | {r['workers'] or 1} | {r['fps']:.1f} | {scale} | {share} |"
        )
    text = "\n".join(lines)
    print(text)
    (out / "bench_online.md").write_text(text + "\n")
    (out / "bench_online.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
