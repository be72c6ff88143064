"""RL throughput: environment steps/s and PPO updates/s per core, and where an iteration goes.

    python scripts/bench/rl.py                                        # state and RGB, random init
    python scripts/bench/rl.py obs_modes=[state] checkpoint_state=runs/rl/smlp100/seed_0
    python scripts/bench/rl.py obs_modes=[rgb] checkpoint_rgb=runs/qs3/run/seed_0 decisions=128

Per observation mode, one process, one core: a ``Collector`` over the RL env
(:class:`mopa_rl.rl.collect.RLWorkerFactory`: one decision = ``n_exec`` env steps, cameras
rendered on demand) with the noisy-chain actor (state: the state-only flow policy; RGB: MoPA).
After a warm-up batch, one batch of ``decisions`` decisions is timed with the base env's steps
(split into steps that render and steps that do not: their difference is the rendering),
the actor's forward (inference) and the rest (collector, transforms); then one PPO update at
the run's defaults (GAE, ``epochs`` x minibatches of ``minibatch_size``). Also the evaluation
loop's frames/s with the same policy (``mopa_rl.eval.runner.run_episodes``, cameras on demand).
Targets (the issue's): update share of an iteration <= 25%; collection env steps/s >= the
evaluation loop's frames/s. Prints a markdown table; writes it and JSON to ``out``.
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
class BenchRLConfig:
    skill: str = "MiniHAB-OpenDrawer-v0"
    obs_modes: list[str] = field(default_factory=lambda: ["state", "rgb"])
    checkpoint_state: str | None = None
    """State-only flow policy (null: model=state_mlp at random init)."""
    checkpoint_rgb: str | None = None
    """MoPA (null: the tiny preset at random init)."""
    decisions: int = 256
    """Decisions timed (after a warm-up batch of as many)."""
    epochs: int = 4
    minibatch_size: int = 128
    max_steps: int = 200
    eval_episodes: int = 2
    """Episodes of the evaluation loop timed (0: skip)."""
    threads: int = 1
    out: str = "bench_out/rl"


ConfigStore.instance().store(name="bench_rl_schema", node=BenchRLConfig)


class _Timer:
    """Wraps ``obj.name`` and sums the seconds spent in it (``split``: by a flag per call)."""

    def __init__(self, obj: Any, name: str) -> None:
        self.seconds, self.calls, inner = 0.0, 0, getattr(obj, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t
                self.calls += 1

        setattr(obj, name, timed)


def _policy(mode: str, cfg: BenchRLConfig) -> Any:
    import torch

    from mopa_rl.checkpoints import load_trained_policy
    from mopa_rl.models import make_policy
    from mopa_rl.models.config import PolicyConfig

    torch.manual_seed(0)
    path = cfg.checkpoint_state if mode == "state" else cfg.checkpoint_rgb
    if path is not None:
        return load_trained_policy(path, device="cpu")
    if mode == "state":
        from mopa_rl.models.config import MLPConfig

        return make_policy(PolicyConfig(architecture="state_mlp", mlp=MLPConfig()))
    return make_policy(PolicyConfig())


def _measure(mode: str, cfg: BenchRLConfig) -> dict[str, Any]:
    import torch
    from torchrl.collectors import Collector

    from mopa_rl.eval.runner import EpisodeSpec, run_episodes
    from mopa_rl.online.collection import worker_factories
    from mopa_rl.rl import ChainNoise, FlowNoiseActor, FlowPPOLoss, StateValue
    from mopa_rl.rl.collect import RLWorkerFactory
    from mopa_rl.rl.config import RLConfig
    from mopa_rl.rl.ppo import compute_advantage, make_gae, ppo_update
    from mopa_rl.splits import eval_seeds

    defaults = RLConfig(checkpoint="", out="")
    policy = _policy(mode, cfg)
    (worker,) = worker_factories(
        [cfg.skill],
        obs_mode=mode,
        max_steps=cfg.max_steps,
        label=False,
        reward_mode="normalized_dense",
        render_on_demand=True,
    )
    env = RLWorkerFactory(worker, defaults.gamma, defaults.reward, defaults.success_bonus)()
    base = env.base_env
    flags: list[bool] = []
    decide = base._skips_render
    base._skips_render = lambda td: flags.append(decide(td)) or flags[-1]
    steps = _Timer(base, "_step")
    per_step: list[tuple[bool, float]] = []
    inner_step = base._step

    def step(td: Any) -> Any:
        t = time.perf_counter()
        out = inner_step(td)
        per_step.append((flags[-1] if flags else True, time.perf_counter() - t))
        return out

    base._step = step
    noise = ChainNoise(
        policy.cfg.state_dim, policy.chunk_size, policy.embodiment.action_dim, mode="learned"
    )
    actor = FlowNoiseActor(policy, noise, reduce=defaults.log_prob)
    inference = _Timer(actor, "forward")
    collector = Collector(env, policy=actor, frames_per_batch=cfg.decisions, total_frames=-1)
    batches = iter(collector)
    next(batches)  # warm-up: first resets, shader compilation, first calls
    per_step.clear()
    inference.seconds = 0.0
    t0 = time.perf_counter()
    data = next(batches)
    collect = time.perf_counter() - t0
    collector.shutdown()
    del steps

    critic = StateValue(policy.state_normalizer)
    loss = FlowPPOLoss(
        actor,
        critic,
        clip_epsilon=defaults.clip_epsilon,
        normalize_advantage=True,
        critic_coeff=0.5,
        loss_critic_type="l2",
    )
    opt = torch.optim.Adam(loss.parameters(), lr=defaults.lr)
    t1 = time.perf_counter()
    compute_advantage(data, make_gae(critic, defaults.gamma**actor.n_exec, defaults.lmbda))
    actor.cache_encoding(data)  # as the run does with the perception frozen (its default)
    stats = ppo_update(data, loss, opt, epochs=cfg.epochs, minibatch_size=cfg.minibatch_size)
    update = time.perf_counter() - t1

    rendered = [s for skip, s in per_step if not skip]
    plain = [s for skip, s in per_step if skip]
    sim_step = sum(plain) / len(plain) if plain else sum(rendered) / max(len(rendered), 1)
    render = sum(rendered) - sim_step * len(rendered) if plain else 0.0
    env_steps = len(per_step)
    row = {
        "obs_mode": mode,
        "policy": (cfg.checkpoint_state if mode == "state" else cfg.checkpoint_rgb)
        or ("state_mlp, random init" if mode == "state" else "tiny MoPA, random init"),
        "decisions": cfg.decisions,
        "env_steps": env_steps,
        "env_steps_per_s": env_steps / collect,
        "decisions_per_s": cfg.decisions / collect,
        "updates": stats["updates"],
        "updates_per_s": stats["updates"] / update,
        "collect_s": collect,
        "update_s": update,
        "share": {
            "simulation": sim_step * env_steps / (collect + update),
            "rendering": render / (collect + update),
            "inference": inference.seconds / (collect + update),
            "collector_other": (collect - sum(s for _, s in per_step) - inference.seconds)
            / (collect + update),
            "update": update / (collect + update),
        },
    }
    if cfg.eval_episodes > 0:
        specs = [EpisodeSpec(cfg.skill, 0, s) for s in eval_seeds(0, cfg.eval_episodes)]
        run_episodes(specs[:1], policy, max_steps=5)  # warm-up
        t2 = time.perf_counter()
        with torch.no_grad():
            res = run_episodes(specs, policy, max_steps=cfg.max_steps, render_on_demand=True)
        row["eval_frames_per_s"] = sum(r.steps for r in res) / (time.perf_counter() - t2)
    env.close()
    return row


@hydra.main(version_base="1.3", config_path="../../configs", config_name="bench_rl")
def main(cfg: Any) -> None:
    import torch

    bench: BenchRLConfig = OmegaConf.to_object(cfg)
    torch.set_num_threads(bench.threads)
    out = Path(bench.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [_measure(mode, bench) for mode in bench.obs_modes]
    lines = [
        f"RL on {bench.skill}, one process ({bench.threads} thread), {bench.decisions} decisions "
        f"timed, PPO {bench.epochs} epochs x minibatch {bench.minibatch_size}:",
        "",
        "| obs | policy | env steps/s | decisions/s | PPO updates/s | sim | render | inference "
        "| collector other | update | eval loop frames/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["share"]
        ev = f"{r['eval_frames_per_s']:.1f}" if "eval_frames_per_s" in r else ""
        lines.append(
            f"| {r['obs_mode']} | {r['policy']} | {r['env_steps_per_s']:.1f} | "
            f"{r['decisions_per_s']:.1f} | {r['updates_per_s']:.1f} | "
            + " | ".join(
                f"{100 * s[k]:.0f}%"
                for k in ("simulation", "rendering", "inference", "collector_other", "update")
            )
            + f" | {ev} |"
        )
    text = "\n".join(lines)
    print(text)
    tmp = out / "bench_rl.md.tmp"
    tmp.write_text(text + "\n")
    tmp.replace(out / "bench_rl.md")
    tmp = out / "bench_rl.json.tmp"
    tmp.write_text(json.dumps(rows, indent=2))
    tmp.replace(out / "bench_rl.json")


if __name__ == "__main__":
    main()
