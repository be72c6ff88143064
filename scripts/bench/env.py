"""Env throughput: a raw gymnasium loop vs ``ManiSkillEnv.rollout`` vs ``MultiSyncCollector``.

Runs, in one process tree and on the same env (default: PickCube-v1 with Fetch), in state mode
and in RGB mode (two 128x128 cameras):

  (a) a raw gymnasium loop over the ManiSkill env (13-D actions, reset when done),
  (b) ``ManiSkillEnv.rollout`` with the same actions (11-D, expanded by the wrapper),
  (c) ``MultiSyncCollector`` with 1 and 2 worker processes (random policy).

The wrapper's overhead is (b) against (a); its split between our ``_step``/``_reset`` code and
TorchRL's generic rollout loop is measured by timing the calls. Prints a markdown table and
writes it (plus JSON) to ``out``.

    python scripts/bench/env.py                      # defaults
    python scripts/bench/env.py steps=2000 rgb_steps=200 workers=[1,2]
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from mopa_rl.envs import ManiSkillEnv
from mopa_rl.envs.config import EnvConfig, make_env_from_config, register_env_configs


@dataclass
class BenchEnvConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    steps: int = 1000
    """Steps per measurement in state mode."""
    rgb_steps: int = 120
    """Steps per measurement in RGB mode."""
    repeats: int = 3
    """Alternating (a)/(b) repeats; the median is reported."""
    collector_frames: int = 2000
    """Frames per collector measurement in state mode (RGB: a tenth)."""
    workers: list[int] = field(default_factory=lambda: [1, 2])
    modes: list[str] = field(default_factory=lambda: ["state", "rgb"])
    out: str = "bench_out/env"


register_env_configs()
ConfigStore.instance().store(name="bench_env_schema", node=BenchEnvConfig)


class _ReplayPolicy:
    """Writes pre-drawn whole-body actions, so (a) and (b) step with identical actions."""

    def __init__(self, actions: torch.Tensor) -> None:
        self.actions, self.i = actions, 0

    def __call__(self, td: Any) -> Any:
        td.set("action", self.actions[self.i % len(self.actions)])
        self.i += 1
        return td


class _Timer:
    """Accumulates the wall time of calls to a wrapped function."""

    def __init__(self, fn: Any) -> None:
        self.fn, self.total = fn, 0.0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.total += time.perf_counter() - t


def _raw_loop(env: ManiSkillEnv, robot_actions: torch.Tensor, steps: int) -> float:
    gym_env = env.gym_env
    gym_env.reset(seed=0)
    t = time.perf_counter()
    for i in range(steps):
        _, _, terminated, truncated, _ = gym_env.step(robot_actions[i % len(robot_actions)])
        if bool((terminated | truncated).any()):
            gym_env.reset()
    return steps / (time.perf_counter() - t)


def _rollout(env: ManiSkillEnv, actions: torch.Tensor, steps: int) -> tuple[float, float, float]:
    """Steps/s of ``env.rollout`` and the share of wall time in (our code, ManiSkill)."""
    step_timer, reset_timer = _Timer(env._step), _Timer(env._reset)
    sim_step, sim_reset = _Timer(env.gym_env.step), _Timer(env.gym_env.reset)
    env._step, env._reset = step_timer, reset_timer
    env.gym_env.step, env.gym_env.reset = sim_step, sim_reset
    try:
        env.reset()
        for t_ in (step_timer, reset_timer, sim_step, sim_reset):
            t_.total = 0.0
        t = time.perf_counter()
        env.rollout(steps, policy=_ReplayPolicy(actions), break_when_any_done=False)
        wall = time.perf_counter() - t
    finally:
        del env._step, env._reset, env.gym_env.step, env.gym_env.reset
    sim = sim_step.total + sim_reset.total
    ours = step_timer.total + reset_timer.total - sim
    return steps / wall, ours / wall, sim / wall


def _collector_fps(cfg: BenchEnvConfig, mode: str, workers: int, frames: int) -> float:
    from torchrl.collectors import MultiSyncCollector

    make = partial(make_env_from_config, cfg.env, obs_mode=mode)
    per_batch = max(workers * 50, frames // 10)
    collector = MultiSyncCollector(
        [make] * workers,
        policy=None,
        frames_per_batch=per_batch,
        total_frames=frames + per_batch,
        cat_results="stack",
    )
    try:
        it = iter(collector)
        next(it)  # warm-up: process start, scene build, shader compilation
        t, n = time.perf_counter(), 0
        for batch in it:
            n += batch.numel()
        return n / (time.perf_counter() - t)
    finally:
        collector.shutdown()


def _bench_mode(cfg: BenchEnvConfig, mode: str) -> dict[str, Any]:
    steps = cfg.steps if mode == "state" else cfg.rgb_steps
    env = make_env_from_config(cfg.env, obs_mode=mode)
    env.set_seed(0)
    gen = torch.Generator().manual_seed(0)
    actions = torch.rand(steps, *env.action_spec.shape, generator=gen) * 2 - 1
    robot_actions = env.embodiment.to_robot_action(actions)
    _raw_loop(env, robot_actions, min(steps, 50))  # warm-up
    raw, wrapped, ours, sim = [], [], [], []
    for _ in range(cfg.repeats):
        raw.append(_raw_loop(env, robot_actions, steps))
        r, o, s = _rollout(env, actions, steps)
        wrapped.append(r)
        ours.append(o)
        sim.append(s)
    env.close()
    row: dict[str, Any] = {
        "mode": mode,
        "raw_gym_steps_per_s": statistics.median(raw),
        "rollout_steps_per_s": statistics.median(wrapped),
        "share_ours": statistics.median(ours),
        "share_sim": statistics.median(sim),
    }
    row["overhead"] = row["raw_gym_steps_per_s"] / row["rollout_steps_per_s"] - 1
    frames = cfg.collector_frames if mode == "state" else max(cfg.collector_frames // 10, 100)
    for w in cfg.workers:
        row[f"collector_{w}w_fps"] = _collector_fps(cfg, mode, w, frames)
    if len(cfg.workers) > 1:
        lo, hi = min(cfg.workers), max(cfg.workers)
        row["collector_scaling"] = row[f"collector_{hi}w_fps"] / row[f"collector_{lo}w_fps"]
    return row


def _table(rows: list[dict[str, Any]], workers: list[int]) -> str:
    head = [
        "mode",
        "(a) raw gym steps/s",
        "(b) rollout steps/s",
        "overhead (b vs a)",
        "of which ours",
        "of which TorchRL",
    ]
    head += [f"(c) collector {w}w frames/s" for w in workers]
    if len(workers) > 1:
        head.append(f"{max(workers)}w / {min(workers)}w")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        # Of the wall time of (b): sim share + ours + TorchRL = 1, and overhead = (ours + torchrl) / sim.
        ours_rel = r["share_ours"] / r["share_sim"]
        torchrl_rel = (1 - r["share_sim"] - r["share_ours"]) / r["share_sim"]
        cells = [
            r["mode"],
            f"{r['raw_gym_steps_per_s']:.1f}",
            f"{r['rollout_steps_per_s']:.1f}",
            f"{100 * r['overhead']:+.1f}%",
            f"{100 * ours_rel:.1f}%",
            f"{100 * torchrl_rel:.1f}%",
        ]
        cells += [f"{r[f'collector_{w}w_fps']:.1f}" for w in workers]
        if len(workers) > 1:
            cells.append(f"{r['collector_scaling']:.2f}x")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


@hydra.main(version_base="1.3", config_path="../../configs", config_name="bench_env")
def main(cfg: Any) -> None:
    bench: BenchEnvConfig = OmegaConf.to_object(cfg)
    torch.set_num_threads(1)
    rows = [_bench_mode(bench, mode) for mode in bench.modes]
    table = _table(rows, list(bench.workers))
    print(f"\nenv {bench.env.env_id}, {torch.get_num_threads()} torch thread(s), CPU backend\n")
    print(table)
    out = Path(bench.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_env.md").write_text(table + "\n")
    (out / "bench_env.json").write_text(json.dumps(rows, indent=1))
    print(f"\nwrote {out / 'bench_env.md'} and {out / 'bench_env.json'}")


if __name__ == "__main__":
    main()
