"""MiniHAB benchmark: demonstrator success per skill (state mode), demo throughput (RGB) and
the cost of a state-mode step.

    python scripts/bench/minihab.py                              # 100 episodes per skill, 1 and 2 workers
    python scripts/bench/minihab.py episodes=20 demo_episodes_per_skill=1 workers=[1]
    python scripts/bench/minihab.py 'parts=[step]'               # a step: poses read once vs every read

(1) Each skill's demonstrator runs ``episodes`` held-out episodes (seeds from
``mopa_rl.splits.eval_seeds(eval_run, episodes)``). (2) ``scripts/make_demos.py``'s generator writes
``demo_episodes_per_skill`` successful RGB episodes of every skill of the suite with each worker
count; throughput is successful episodes per minute of wall time, env start-up included. (3) A
raw gymnasium step of each skill in state mode (seeded small random actions, ``step_count`` steps
from a seeded reset), with each pose read once per step (``MiniHABEnv.read_once``, the default)
against read afresh on every use, alternated ``step_repeats`` times in one process. Prints
markdown tables and writes them (plus JSON) to ``out``.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf


@dataclass
class BenchMiniHABConfig:
    suite: str = "MiniHAB-SetTable"
    episodes: int = 100
    """Demonstrator episodes per skill (state mode)."""
    eval_run: int = 0
    """Evaluation run whose held-out seeds the demonstrator episodes use."""
    demo_episodes_per_skill: int = 2
    """Successful RGB episodes per skill in each throughput measurement."""
    workers: list[int] = field(default_factory=lambda: [1, 2])
    robot_mesh_keep: list[Any] = field(default_factory=lambda: [None])
    """(2): robot mesh settings to time (null: original meshes; 0.25: decimated)."""
    parts: list[str] = field(default_factory=lambda: ["success", "throughput"])
    """Which measurements to run: success, throughput, step."""
    step_count: int = 150
    """(3): steps per timing."""
    step_repeats: int = 5
    """(3): alternating timings per setting (the median is reported)."""
    out: str = "bench_out/minihab"


ConfigStore.instance().store(name="bench_minihab_schema", node=BenchMiniHABConfig)


def _success_table(cfg: BenchMiniHABConfig) -> tuple[str, list[dict[str, Any]]]:
    from mopa_rl.envs.minihab import suite_skills
    from mopa_rl.envs.minihab.evaluation import run_demonstrator
    from mopa_rl.splits import eval_seeds

    rows = []
    for skill in suite_skills(cfg.suite):
        stats = run_demonstrator(skill, eval_seeds(cfg.eval_run, cfg.episodes))
        rows.append(stats.to_dict())
        print(
            f"[bench_minihab] {skill}: {stats.success_rate:.0%} ({stats.seconds:.0f} s)", flush=True
        )
    lines = [
        "| skill | demonstrator success | episodes | mean steps | s / episode |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env_id']} | {100 * r['success_rate']:.0f}% | {r['episodes']} | "
            f"{r['mean_steps']:.0f} | {r['seconds'] / r['episodes']:.2f} |"
        )
    mean = sum(r["success_rate"] for r in rows) / len(rows)
    lines.append(f"| **mean** | **{100 * mean:.1f}%** | | | |")
    return "\n".join(lines), rows


def _throughput_table(cfg: BenchMiniHABConfig, out: Path) -> tuple[str, list[dict[str, Any]]]:
    from mopa_rl.envs import resolve_backends
    from mopa_rl.envs.minihab import suite_skills
    from mopa_rl.envs.minihab.demo_generation import DemoJob, generate_demos

    rows = []
    keeps = [None if k in (None, "null") else float(k) for k in cfg.robot_mesh_keep]
    for keep, workers in ((k, w) for k in keeps for w in cfg.workers):
        folder = out / f"demos_w{workers}_keep{keep}"
        shutil.rmtree(folder, ignore_errors=True)
        job = DemoJob(
            skills=suite_skills(cfg.suite),
            episodes_per_skill=cfg.demo_episodes_per_skill,
            seed=0,
            out=folder,
            workers=workers,
            render_backend=resolve_backends("cpu", "auto", 1)[1],
            progress=False,
            robot_mesh_keep=keep,
        )
        t0 = time.perf_counter()
        summary = generate_demos(job)
        wall = time.perf_counter() - t0
        done = sum(summary[s]["successful"] for s in job.skills)
        rows.append(
            {
                "workers": workers,
                "robot_mesh_keep": keep,
                "episodes": done,
                "seconds": wall,
                "per_minute": 60 * done / wall,
            }
        )
        print(
            f"[bench_minihab] {workers} worker(s), robot meshes {keep or 'original'}: {done} "
            f"episodes in {wall:.0f} s",
            flush=True,
        )
        shutil.rmtree(folder, ignore_errors=True)
    lines = [
        "| robot meshes | workers | successful episodes | wall s | episodes / min |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['robot_mesh_keep'] or 'original'} | {r['workers']} | {r['episodes']} | "
        f"{r['seconds']:.0f} | {r['per_minute']:.1f} |"
        for r in rows
    ]
    return "\n".join(lines), rows


def _step_us(env: Any, robot_actions: Any, steps: int) -> float:
    env.reset(seed=1)
    t0 = time.perf_counter()
    for a in robot_actions[:steps]:
        env.step(a)
    return 1e6 * (time.perf_counter() - t0) / steps


def _step_table(cfg: BenchMiniHABConfig) -> tuple[str, list[dict[str, Any]]]:
    import statistics

    import torch

    from mopa_rl.envs import make_env
    from mopa_rl.envs.minihab import suite_skills

    rows = []
    for skill in suite_skills(cfg.suite):
        env = make_env(skill, obs_mode="state", max_episode_steps=cfg.step_count + 1)
        gen = torch.Generator().manual_seed(0)
        actions = 0.2 * (torch.rand(cfg.step_count, *env.action_spec.shape, generator=gen) * 2 - 1)
        robot_actions = env.embodiment.to_robot_action(actions)
        gym_env, sim = env.gym_env, env.gym_env.unwrapped
        times: dict[bool, list[float]] = {True: [], False: []}
        try:
            _step_us(gym_env, robot_actions, 10)  # warm-up
            for _ in range(cfg.step_repeats):
                for once in (True, False):
                    sim.read_once = once
                    times[once].append(_step_us(gym_env, robot_actions, cfg.step_count))
        finally:
            sim.read_once = True
            env.close()
        once, every = statistics.median(times[True]), statistics.median(times[False])
        rows.append({"env_id": skill, "read_once_us": once, "every_read_us": every})
        print(f"[bench_minihab] {skill}: {once:.0f} vs {every:.0f} us a step", flush=True)
    lines = [
        "| skill | poses read once (us / step) | read on every use (us / step) | speed-up |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {r['env_id']} | {r['read_once_us']:.0f} | {r['every_read_us']:.0f} | "
        f"{r['every_read_us'] / r['read_once_us']:.2f}x |"
        for r in rows
    ]
    return "\n".join(lines), rows


@hydra.main(version_base="1.3", config_path="../../configs", config_name="bench_minihab")
def main(cfg: Any) -> None:
    bench: BenchMiniHABConfig = OmegaConf.to_object(cfg)
    unknown = set(bench.parts) - {"success", "throughput", "step"}
    if unknown:
        raise ValueError(
            f"parts may contain 'success', 'throughput' and 'step', got {sorted(unknown)}"
        )
    out = Path(bench.out)
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {}
    text = []
    if "success" in bench.parts:
        table, report["success"] = _success_table(bench)
        text.append(
            f"Demonstrator success, state mode, {bench.episodes} held-out episodes per skill:\n\n{table}"
        )
    if "throughput" in bench.parts:
        table, report["throughput"] = _throughput_table(bench, out)
        text.append(f"Demo throughput, RGB (2 x 128x128 cameras), CPU:\n\n{table}")
    if "step" in bench.parts:
        table, report["step"] = _step_table(bench)
        text.append(f"A raw state-mode step ({bench.step_count} steps, one thread):\n\n{table}")
    markdown = "\n\n".join(text)
    print(markdown)
    (out / "bench_minihab.md").write_text(markdown + "\n")
    (out / "bench_minihab.json").write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
