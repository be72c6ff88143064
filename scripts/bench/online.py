"""Online collection benchmark: frames/s with MoPA in the loop for 1..N worker processes, and the
share of collection time spent in policy inference.

    python scripts/bench/online.py                                  # tiny MoPA (random init), RGB
    python scripts/bench/online.py checkpoint=runs/tiny workers=[1,2] frames=600
    python scripts/bench/online.py suite=MiniHAB-SetTable workers=[2,7] frames=1400   # all skills
    python scripts/bench/online.py suite=MiniHAB-SetTable workers=[2,7] obs_mode=state beta=1
    python scripts/bench/online.py workers=[1] label_horizon=4                 # chunk-consistent labels
    python scripts/bench/online.py workers=[] eval_episodes=4 n_exec=[1,2,4]   # cameras on demand
    python scripts/bench/online.py workers=[] eval_episodes=4 free_policy=true # ... and with no model call

(1) ``MultiSyncCollector`` (``mopa_rl.online.make_collector``) with the mixture policy at beta=0
(the learner acts every step: 2 of 4 actions, then replan), each worker one CPU simulation of
``skill`` with the demonstrator labeller; frames/s after one warm-up batch. With ``suite``: one env
slot per skill of the suite, dealt to ``workers`` worker processes (a worker with several cycles
through them episode by episode), so ``workers=[2,7]`` compares 2 cycling workers with one per
skill. (2) Single skill only: the same policy in an in-process ``Collector``, with the learner's
forward timed: inference share = time inside the policy / wall time. (3) ``eval_episodes > 0``:
the evaluation loop (``mopa_rl.eval.runner.run_episodes``, one process, held-out seeds) with the
cameras rendered every step against rendered on demand (only the observations the executor
replans from), for each ``n_exec``: frames/s and the ratio, the same episodes either way; with
``free_policy`` also both with MoPA's chunks replayed from a recorded run (the same episodes with
no model call: what the env side allows); ``eval_repeats`` alternating timings, medians.
Prints markdown tables and writes them (plus JSON) to ``out``.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterator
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
    """The demonstrator's share of the mixture (1: the demonstrator acts, MoPA is never called)."""
    checkpoint: str | None = None
    """MoPA checkpoint or run folder (null: the tiny preset at random init)."""
    workers: list[int] = field(default_factory=lambda: [1, 2])
    frames: int = 400
    """Frames timed per measurement (after a warm-up batch)."""
    max_steps: int = 50
    """Episode length (short episodes keep the batches small)."""
    eval_episodes: int = 0
    """(3): episodes per measurement of the evaluation loop (0: skip)."""
    n_exec: list[int] = field(default_factory=lambda: [2])
    """(3): actions executed per chunk."""
    robot_mesh_keep: float | None = None
    """(3): also time cameras on demand with the robot rendered from decimated meshes."""
    free_policy: bool = False
    """(3): also time both with MoPA's chunks replayed from a recorded run (the same episodes,
    executor, env and cameras; no model call): the speed-up rendering on demand alone allows."""
    eval_repeats: int = 1
    """(3): alternating timings of each setting (the median is reported)."""
    label_horizon: int = 1
    """(1), (2): the labeller's chunk (DaggerConfig labels=demonstrator_chunk: 4, the policy's
    H); 1: one-step labels. Compare two runs for the cost of chunk-consistent labels."""
    out: str = "bench_out/online"


ConfigStore.instance().store(name="bench_online_schema", node=BenchOnlineConfig)


def _policy(cfg: BenchOnlineConfig) -> Any:
    import torch

    from mopa_rl.checkpoints import load_trained_policy
    from mopa_rl.models import MoPAPolicy, make_chunk_executor, make_policy
    from mopa_rl.models.config import PolicyConfig

    torch.manual_seed(0)
    if cfg.checkpoint is None:
        policy = make_policy(PolicyConfig())
    else:
        policy = load_trained_policy(cfg.checkpoint, device="cpu", expected=MoPAPolicy)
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
            label_horizon=cfg.label_horizon,
        )
        try:
            fps, n = _frames_per_s(collector, cfg.frames)
        finally:
            collector.shutdown()
        rows.append(
            {
                "collector": "MultiSyncCollector",
                "workers": workers,
                "label_horizon": cfg.label_horizon,
                "frames": n,
                "fps": fps,
            }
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
        label_horizon=cfg.label_horizon,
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
        "label_horizon": cfg.label_horizon,
        "frames": n,
        "fps": fps,
        "inference_share": share,
    }


def _eval_loop(cfg: BenchOnlineConfig) -> list[dict[str, Any]]:
    """(3): frames/s of the evaluation loop, cameras every step vs on demand, per n_exec (the
    median of ``eval_repeats`` alternating timings of each setting)."""
    import statistics

    import torch

    from mopa_rl.eval.runner import EpisodeSpec, run_episodes
    from mopa_rl.splits import eval_seeds

    policy = _policy(cfg).actor  # the executor's policy; run_episodes wraps it again
    specs = [EpisodeSpec(cfg.skill, 0, s) for s in eval_seeds(0, cfg.eval_episodes)]
    run_episodes(specs[:1], policy, max_steps=5)  # warm-up: shader compilation, first calls
    lod = {"robot_mesh_keep": cfg.robot_mesh_keep} if cfg.robot_mesh_keep is not None else None
    if lod:
        run_episodes(specs[:1], policy, max_steps=5, env_kwargs=lod)  # its warm-up

    def fps(lazy: bool, env_kwargs: Any = None) -> float:
        t0 = time.perf_counter()
        res = run_episodes(
            specs,
            policy,
            max_steps=cfg.max_steps,
            n_exec=n_exec,
            render_on_demand=lazy,
            env_kwargs=env_kwargs,
        )
        return sum(r.steps for r in res) / (time.perf_counter() - t0)

    rows = []
    with torch.no_grad():
        for n_exec in cfg.n_exec:
            replay = _ChunkReplay(policy) if cfg.free_policy else None
            if replay is not None:
                with replay.recording():  # MoPA's own chunks, in call order
                    fps(True)
            timings: dict[str, list[float]] = {}
            for _ in range(cfg.eval_repeats):
                timings.setdefault("every_step", []).append(fps(False))
                timings.setdefault("on_demand", []).append(fps(True))
                if lod:
                    timings.setdefault("on_demand_lod", []).append(fps(True, lod))
                if replay is not None:
                    with replay.replaying():
                        timings.setdefault("every_step_free", []).append(fps(False))
                    with replay.replaying():
                        timings.setdefault("on_demand_free", []).append(fps(True))
            row = {"n_exec": n_exec} | {k: statistics.median(v) for k, v in timings.items()}
            rows.append(row)
            print(
                f"[bench_online] eval n_exec={n_exec}: every step {row['every_step']:.1f}, "
                f"on demand {row['on_demand']:.1f} frames/s "
                f"({row['on_demand'] / row['every_step']:.2f}x)",
                flush=True,
            )
    return rows


class _ChunkReplay:
    """Records the chunks ``policy`` samples, then hands them back in the same order instead of
    calling the model: the same episodes (CPU simulation is deterministic), no inference."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.chunks, self._next = policy, [], 0

    @contextlib.contextmanager
    def recording(self) -> Iterator[None]:
        sample = type(self.policy).sample_chunk

        def record(td: Any, generator: Any = None) -> Any:
            chunk = sample(self.policy, td, generator)
            self.chunks.append(chunk.clone())
            return chunk

        with self._patched(record):
            yield

    @contextlib.contextmanager
    def replaying(self) -> Iterator[None]:
        self._next = 0

        def replay(td: Any, generator: Any = None) -> Any:
            if self._next >= len(self.chunks):
                raise RuntimeError("the replayed run asked for more chunks than were recorded")
            self._next += 1
            return self.chunks[self._next - 1].clone()

        with self._patched(replay):
            yield

    @contextlib.contextmanager
    def _patched(self, fn: Any) -> Iterator[None]:
        self.policy.sample_chunk = fn
        try:
            yield
        finally:
            del self.policy.sample_chunk


@hydra.main(version_base="1.3", config_path="../../configs", config_name="bench_online")
def main(cfg: Any) -> None:
    from mopa_rl.online.collection import usable_cpus

    bench: BenchOnlineConfig = OmegaConf.to_object(cfg)
    out = Path(bench.out)
    out.mkdir(parents=True, exist_ok=True)
    if bench.eval_episodes > 0:
        _eval_report(bench, out)
    if not bench.workers:
        return
    rows = _measure(bench)
    base_workers = min(bench.workers)
    base = next((r["fps"] for r in rows if r["workers"] == base_workers), None)
    acting = (
        "the demonstrator"
        if bench.beta >= 1
        else f"MoPA ({bench.checkpoint or 'tiny, random init'})"
    )
    where = f"{bench.suite} (one slot per skill)" if bench.suite else bench.skill
    lines = [
        f"{acting} acting (beta={bench.beta}), {where}, {bench.obs_mode}, "
        + (
            "one-step labels"
            if bench.label_horizon == 1
            else f"{bench.label_horizon}-step chunk labels"
        )
        + f", CPU ({usable_cpus()} usable cores):",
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


def _eval_report(bench: BenchOnlineConfig, out: Path) -> None:
    rows = _eval_loop(bench)
    lines = [
        f"Evaluation loop, MoPA ({bench.checkpoint or 'tiny, random init'}), {bench.skill}, "
        f"{bench.eval_episodes} held-out episodes of at most {bench.max_steps} steps, one process:",
        "",
        "| n_exec | cameras every step (frames/s) | cameras on demand (frames/s) | speed-up |"
        + (
            " on demand + robot meshes decimated (frames/s) | speed-up |"
            if bench.robot_mesh_keep
            else ""
        )
        + (
            " no model call: every step / on demand (frames/s) | speed-up |"
            if bench.free_policy
            else ""
        ),
        "|---|---|---|---|"
        + ("---|---|" if bench.robot_mesh_keep else "")
        + ("---|---|" if bench.free_policy else ""),
    ]
    for r in rows:
        line = (
            f"| {r['n_exec']} | {r['every_step']:.1f} | {r['on_demand']:.1f} | "
            f"{r['on_demand'] / r['every_step']:.2f}x |"
        )
        if "on_demand_lod" in r:
            line += f" {r['on_demand_lod']:.1f} | {r['on_demand_lod'] / r['every_step']:.2f}x |"
        if "on_demand_free" in r:
            ratio = r["on_demand_free"] / r["every_step_free"]
            line += f" {r['every_step_free']:.1f} / {r['on_demand_free']:.1f} | {ratio:.2f}x |"
        lines.append(line)
    text = "\n".join(lines)
    print(text)
    (out / "bench_eval.md").write_text(text + "\n")
    (out / "bench_eval.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
