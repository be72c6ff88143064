"""Env throughput: a raw gymnasium loop vs ``ManiSkillEnv.rollout`` vs ``MultiSyncCollector``.

Runs, in one process tree and on the same env (default: PickCube-v1 with Fetch), in state mode
and in RGB mode (two 128x128 cameras):

  (a) a raw gymnasium loop over the ManiSkill env (13-D actions, reset when done),
  (b) ``ManiSkillEnv.rollout`` with the same actions (11-D, expanded by the wrapper),
  (c) ``MultiSyncCollector`` with 1 and 2 worker processes (random policy).

The wrapper's overhead is (b) against (a); its split between our ``_step``/``_reset`` code and
TorchRL's generic rollout loop is measured by timing the calls. The same split without the
simulator's noise, in microseconds per step:

  (d) ``ManiSkillEnv.rollout`` over a free simulator (ManiSkill's ``step``/``reset`` replaced by
      a recorded output, truncating every ``free_episode`` steps): our code + TorchRL's loop;
  (e) TorchRL's floor: ``rollout`` of an env with the same specs whose ``_step``/``_reset`` return
      a shallow copy of a recorded output: what any TorchRL env with these keys pays per step;
      also without the language instruction, the ``info`` entries or both (what each costs), and
      with only the state, reward and done flags (the least any env carries).

The time (b) spends in Python's garbage collector is reported beside them: ``env.freeze_gc=true``
keeps the ~500k objects alive after the env is built out of its scans (off by default). Prints a markdown table and writes it (plus JSON) to ``out``.

    python scripts/bench/env.py                      # defaults
    python scripts/bench/env.py steps=2000 rgb_steps=200 workers=[1,2]
"""

from __future__ import annotations

import gc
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
from torchrl.envs import EnvBase

from mopa_rl.envs import ManiSkillEnv
from mopa_rl.envs.config import EnvConfig, make_env_from_config, register_env_configs
from mopa_rl.keys import OBSERVE_NEXT_KEY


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
    free_steps: int = 1000
    """Steps per (d)/(e) measurement (state mode only)."""
    free_repeats: int = 9
    """Alternating (d)/(e) repeats; the median is reported (single runs vary by 2x here)."""
    free_episode: int = 50
    """Episode length of the free simulator of (d)/(e) (a reset every that many steps)."""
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


class _GcClock:
    """Wall time spent in Python's garbage collector while active (``gc.callbacks``)."""

    def __init__(self) -> None:
        self.total, self._start = 0.0, 0.0

    def __call__(self, phase: str, _info: dict) -> None:
        if phase == "start":
            self._start = time.perf_counter()
        else:
            self.total += time.perf_counter() - self._start

    def __enter__(self) -> _GcClock:
        gc.callbacks.append(self)
        return self

    def __exit__(self, *_exc: Any) -> None:
        gc.callbacks.remove(self)


def _rollout(
    env: ManiSkillEnv, actions: torch.Tensor, steps: int
) -> tuple[float, float, float, float]:
    """Steps/s of ``env.rollout``, the share of wall time in (our code, ManiSkill) and the
    microseconds per step spent collecting garbage (wherever it happened)."""
    step_timer, reset_timer = _Timer(env._step), _Timer(env._reset)
    sim_step, sim_reset = _Timer(env.gym_env.step), _Timer(env.gym_env.reset)
    env._step, env._reset = step_timer, reset_timer
    env.gym_env.step, env.gym_env.reset = sim_step, sim_reset
    try:
        env.reset()
        for t_ in (step_timer, reset_timer, sim_step, sim_reset):
            t_.total = 0.0
        with _GcClock() as gc_clock:
            t = time.perf_counter()
            env.rollout(steps, policy=_ReplayPolicy(actions), break_when_any_done=False)
            wall = time.perf_counter() - t
    finally:
        del env._step, env._reset, env.gym_env.step, env.gym_env.reset
    sim = sim_step.total + sim_reset.total
    ours = step_timer.total + reset_timer.total - sim
    return steps / wall, ours / wall, sim / wall, 1e6 * gc_clock.total / steps


class _FloorEnv(EnvBase):
    """An env with ``env``'s specs whose steps and resets return shallow copies of recorded
    outputs (new tensordicts over the same tensors): the least any env with these keys does."""

    batch_locked = True

    def __init__(
        self, env: ManiSkillEnv, reset_td: Any, step_td: Any, episode: int, drop: tuple = ()
    ) -> None:
        super().__init__(device=env.device, batch_size=env.batch_size)
        self.observation_spec = env.observation_spec.clone()
        for key in drop:  # the floor without these entries (what carrying them costs)
            del self.observation_spec[key]
        reset_td, step_td = reset_td.exclude(*drop), step_td.exclude(*drop)
        self.action_spec = env.action_spec.clone()
        self.reward_spec = env.reward_spec.clone()
        self.done_spec = env.done_spec.clone()
        if env.state_spec is not None and len(env.state_spec.keys()):
            self.state_spec = env.state_spec.clone()
        last = step_td.clone()
        last["truncated"].fill_(True)
        last["done"].fill_(True)
        self._reset_td, self._step_td, self._last_td = reset_td, step_td, last
        self._episode, self._t = episode, 0

    def _reset(self, tensordict: Any = None, **kwargs: Any) -> Any:
        self._t = 0
        return self._reset_td.copy()

    def _step(self, tensordict: Any) -> Any:
        self._t += 1
        return (self._last_td if self._t % self._episode == 0 else self._step_td).copy()

    def _set_seed(self, seed: int | None) -> None:
        pass


#: Floors of (e) measured besides the full one: without the entries named (their cost per step).
FLOOR_VARIANTS: dict[str, tuple[str, ...]] = {
    "all keys": (),
    "no instruction": ("language_instruction",),
    "no info": ("info",),
    "neither": ("language_instruction", "info"),
    # Only what any env returns (state, reward, done flags): TorchRL's loop at its smallest.
    "state, reward, done": ("language_instruction", "info", "episode_seed", "success", "fail"),
}


def _free_sim_rollouts(
    env: ManiSkillEnv, actions: torch.Tensor, steps: int, episode: int
) -> tuple[float, dict[str, float]]:
    """(d) and (e): microseconds per step of ``rollout`` over a free simulator and of the floor
    (for each of :data:`FLOOR_VARIANTS`)."""
    gym_env = env.gym_env
    obs, info = gym_env.reset(seed=0)
    step_out = gym_env.step(env.embodiment.to_robot_action(actions[0]))
    t = [0]

    def free_step(_action: Any) -> tuple:
        t[0] += 1
        o, r, terminated, _, i = step_out
        return o, r, terminated, torch.tensor([t[0] % episode == 0]), i

    def free_reset(*_args: Any, **_kwargs: Any) -> tuple:
        t[0] = 0
        return obs, info

    reset_td = env.reset()
    step_td = env.step(reset_td.set("action", actions[0]))["next"].exclude(OBSERVE_NEXT_KEY)
    envs = {"free simulator": env} | {
        name: _FloorEnv(env, reset_td.exclude("action"), step_td, episode, drop)
        for name, drop in FLOOR_VARIANTS.items()
    }
    gym_env.step, gym_env.reset = free_step, free_reset
    try:
        out = {}
        for name, e in envs.items():
            e.reset()
            t0 = time.perf_counter()
            e.rollout(steps, policy=_ReplayPolicy(actions), break_when_any_done=False)
            out[name] = 1e6 * (time.perf_counter() - t0) / steps
    finally:
        del gym_env.step, gym_env.reset
    return out.pop("free simulator"), out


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
    raw, wrapped, ours, sim, gc_us = [], [], [], [], []
    for _ in range(cfg.repeats):
        raw.append(_raw_loop(env, robot_actions, steps))
        r, o, s, g = _rollout(env, actions, steps)
        wrapped.append(r)
        ours.append(o)
        sim.append(s)
        gc_us.append(g)
    free, floors = [], []
    if mode == "state":
        for _ in range(cfg.free_repeats):
            d, e = _free_sim_rollouts(env, actions, cfg.free_steps, cfg.free_episode)
            free.append(d)
            floors.append(e)
    env.close()
    row: dict[str, Any] = {
        "mode": mode,
        "raw_gym_steps_per_s": statistics.median(raw),
        "rollout_steps_per_s": statistics.median(wrapped),
        "share_ours": statistics.median(ours),
        "share_sim": statistics.median(sim),
        "gc_us_per_step": statistics.median(gc_us),
        "freeze_gc": bool(cfg.env.freeze_gc),
    }
    row["overhead"] = row["raw_gym_steps_per_s"] / row["rollout_steps_per_s"] - 1
    if free:
        row["free_sim_us_per_step"] = statistics.median(free)
        row["torchrl_floor_us_per_step"] = statistics.median(f["all keys"] for f in floors)
        row["torchrl_floor_variants_us_per_step"] = {
            name: statistics.median(f[name] for f in floors) for name in FLOOR_VARIANTS
        }
        row["raw_us_per_step"] = 1e6 / row["raw_gym_steps_per_s"]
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
        "garbage collection, us/step",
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
            f"{r['gc_us_per_step']:.0f}",
        ]
        cells += [f"{r[f'collector_{w}w_fps']:.1f}" for w in workers]
        if len(workers) > 1:
            cells.append(f"{r['collector_scaling']:.2f}x")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _free_sim_table(rows: list[dict[str, Any]]) -> str:
    """(d)/(e): the per-step overhead in microseconds, and as a share of a raw step."""
    head = [
        "mode",
        "raw step us",
        "(d) rollout, free simulator, us/step",
        "(e) TorchRL floor, us/step",
        "ours (d - e), us/step",
        "ours / raw step",
        "floor / raw step",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if "free_sim_us_per_step" not in r:
            continue
        raw, d, e = r["raw_us_per_step"], r["free_sim_us_per_step"], r["torchrl_floor_us_per_step"]
        cells = [r["mode"], f"{raw:.0f}", f"{d:.0f}", f"{e:.0f}", f"{d - e:.0f}"]
        cells += [f"{100 * (d - e) / raw:.1f}%", f"{100 * e / raw:.1f}%"]
        lines.append("| " + " | ".join(cells) + " |")
    variants = [r for r in rows if "torchrl_floor_variants_us_per_step" in r]
    if variants:
        lines += [
            "",
            "| mode | " + " | ".join(f"(e) floor, {n}, us/step" for n in FLOOR_VARIANTS) + " |",
        ]
        lines.append("|" + "---|" * (len(FLOOR_VARIANTS) + 1))
        for r in variants:
            v = r["torchrl_floor_variants_us_per_step"]
            lines.append(
                f"| {r['mode']} | " + " | ".join(f"{v[n]:.0f}" for n in FLOOR_VARIANTS) + " |"
            )
    return "\n".join(lines)


@hydra.main(version_base="1.3", config_path="../../configs", config_name="bench_env")
def main(cfg: Any) -> None:
    bench: BenchEnvConfig = OmegaConf.to_object(cfg)
    torch.set_num_threads(1)
    rows = [_bench_mode(bench, mode) for mode in bench.modes]
    table = _table(rows, list(bench.workers))
    if any("free_sim_us_per_step" in r for r in rows):
        table += "\n\n" + _free_sim_table(rows)
    print(f"\nenv {bench.env.env_id}, {torch.get_num_threads()} torch thread(s), CPU backend\n")
    print(table)
    out = Path(bench.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_env.md").write_text(table + "\n")
    (out / "bench_env.json").write_text(json.dumps(rows, indent=1))
    print(f"\nwrote {out / 'bench_env.md'} and {out / 'bench_env.json'}")


if __name__ == "__main__":
    main()
