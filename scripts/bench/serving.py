"""Batched inference benchmark: one policy copy behind TorchRL's inference server against a copy
per worker process (``mopa_rl.serving.batched``).

    python scripts/bench/serving.py                                   # tiny MoPA, 1 and 2 workers
    python scripts/bench/serving.py checkpoint=runs/tiny workers=[1,2,4,8] requests=50
    python scripts/bench/serving.py parts=[policy,eval] episodes=2 max_steps=20  # with the simulator

(1) ``policy``: W spawned worker processes each send ``requests`` replanning calls (synthetic
observations of the checkpoint's cameras, state and an instruction; no simulator), after two
untimed warm-up calls and a barrier so the timed phases overlap. ``local``: each worker loads its
own copy and splits the cores (``cores // W`` threads); ``server``: one copy in the main process
(on the GPU where there is one) answers all of them in batches. Reported: aggregate requests/s,
mean latency per request, the server's mean batch size, and the start-up (loading) time.
(2) ``eval``: the evaluation loop (``run_episodes_parallel``, held-out seeds, W workers) on
``skill`` with either kind of inference: episodes/s, whether both gave the same successes and
episode lengths, and the largest difference in return (float rounding of batched kernels and of
other thread counts can move a closed-loop episode a little).
Prints markdown tables and writes them (plus JSON) to ``out``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

INSTRUCTION = "pick up the apple from the counter"


@dataclass
class BenchServingConfig:
    checkpoint: str | None = None
    """A MoPA run or checkpoint (null: the tiny preset at random init, saved to a temp folder)."""
    parts: list[str] = field(default_factory=lambda: ["policy"])
    """policy (inference only, no simulator) and/or eval (the evaluation loop)."""
    workers: list[int] = field(default_factory=lambda: [1, 2])
    requests: int = 20
    """(1): timed requests per worker."""
    max_batch_size: int | None = None
    """Server batch limit (null: the number of workers)."""
    device: str | None = None
    """The served copy's device (null: cuda when available, else cpu)."""
    threads: int | None = None
    """Torch threads of each local copy and of the served copy (null: usable cores // workers
    and usable cores). 1 when another job keeps a core busy: OpenMP threads that wait for a
    thread sharing a core with that job make every call many times slower."""
    skill: str = "MiniHAB-OpenDrawer-v0"
    """(2): the skill evaluated."""
    episodes: int = 2
    """(2): held-out episodes per measurement."""
    max_steps: int = 20
    """(2): episode length limit."""
    out: str = "bench_out/serving"


ConfigStore.instance().store(name="bench_serving_schema", node=BenchServingConfig)


# -- (1) inference only --------------------------------------------------------------------------
def _layout(ckpt: str) -> tuple[tuple[str, ...], tuple[int, int], int]:
    """(cameras, image (H, W), state size) of the checkpoint, read from its config alone."""
    from mopa_rl.models.checkpoint import read_policy_config

    pcfg, emb = read_policy_config(ckpt)
    cams = () if pcfg.architecture == "state_mlp" else tuple(pcfg.cameras or emb.cameras)
    return cams, tuple(pcfg.image_size), pcfg.state_dim


def _observation(layout: tuple[tuple[str, ...], tuple[int, int], int]) -> Any:
    """A synthetic observation ``[1]`` with the checkpoint's cameras, state and an instruction."""
    import torch
    from tensordict import TensorDict

    from mopa_rl.keys import INSTRUCTION_KEY, STATE_KEY, image_key

    cams, (h, w), state_dim = layout
    g = torch.Generator().manual_seed(0)
    td = TensorDict({STATE_KEY: torch.randn(1, state_dim, generator=g)}, [1])
    for cam in cams:
        td.set(image_key(cam), torch.randint(0, 256, (1, 3, h, w), dtype=torch.uint8, generator=g))
    td.set(INSTRUCTION_KEY, [INSTRUCTION])
    return td


def _worker(actor: Any, index: int, layout: Any, requests: int, threads: int, barrier: Any,
            out: Any) -> None:  # fmt: skip
    """One worker: ``actor`` is a checkpoint path (load a local copy) or a ServedPolicy handle."""
    import torch

    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    if isinstance(actor, str):
        from mopa_rl.checkpoints import load_trained_policy

        actor = load_trained_policy(actor, device="cpu")
    loaded = time.perf_counter() - t0
    actor.set_seed(index)
    obs = _observation(layout)
    with torch.no_grad():
        for _ in range(2):  # warm-up
            actor(obs.clone())
        barrier.wait()
        t0 = time.perf_counter()
        for _ in range(requests):
            actor(obs.clone())
        elapsed = time.perf_counter() - t0
    out.put({"index": index, "elapsed": elapsed, "load_s": loaded})


def _policy_row(cfg: BenchServingConfig, ckpt: str, workers: int, mode: str) -> dict[str, Any]:
    import torch

    from mopa_rl.checkpoints import load_trained_policy
    from mopa_rl.online.collection import usable_cpus
    from mopa_rl.serving import ServerOptions, default_device, serve_policy

    ctx = mp.get_context("spawn")
    barrier, results = ctx.Barrier(workers), ctx.Queue()
    cores, layout = usable_cpus(), _layout(ckpt)

    def run(actors: list[Any], threads: int) -> list[dict[str, Any]]:
        procs = [
            ctx.Process(
                target=_worker, args=(a, i, layout, cfg.requests, threads, barrier, results)
            )
            for i, a in enumerate(actors)
        ]
        for p in procs:
            p.start()
        rows = [results.get(timeout=600) for _ in procs]
        for p in procs:
            p.join()
        return rows

    stats: dict[str, Any] = {}
    t0 = time.perf_counter()
    if mode == "local":
        rows = run([ckpt] * workers, cfg.threads or max(1, cores // workers))
        device = "cpu"
    else:
        device = cfg.device or default_device()
        policy = load_trained_policy(ckpt, device=device)
        torch.set_num_threads(cfg.threads or cores)
        options = ServerOptions(max_batch_size=cfg.max_batch_size, device=device)
        with serve_policy(policy, clients=workers, options=options) as service:
            rows = run(service.handles, 1)  # the workers only send: one thread each
            stats = service.stats()  # warm-up calls included in the mean batch size
    wall = time.perf_counter() - t0
    timed = max(r["elapsed"] for r in rows)
    return {
        "mode": mode,
        "device": device,
        "workers": workers,
        "requests_per_s": workers * cfg.requests / timed,
        "latency_ms": 1000 * sum(r["elapsed"] for r in rows) / (workers * cfg.requests),
        "avg_batch_size": stats.get("avg_batch_size"),
        "load_s": max(r["load_s"] for r in rows),
        "wall_s": wall,
    }


def _policy_table(rows: list[dict[str, Any]], cfg: BenchServingConfig, cores: int) -> str:
    lines = [
        f"Inference only, MoPA ({cfg.checkpoint or 'tiny, random init'}), {cfg.requests} timed "
        f"requests per worker, {cores} usable cores, torch threads "
        f"{cfg.threads or 'cores // workers (local), cores (server)'}:",
        "",
        "| workers | inference | device | requests/s | latency (ms) | mean batch | vs local |",
        "|---|---|---|---|---|---|---|",
    ]
    local = {r["workers"]: r["requests_per_s"] for r in rows if r["mode"] == "local"}
    for r in rows:
        batch = f"{r['avg_batch_size']:.2f}" if r["avg_batch_size"] else ""
        ratio = r["requests_per_s"] / local[r["workers"]] if r["workers"] in local else None
        lines.append(
            f"| {r['workers']} | {r['mode']} | {r['device']} | {r['requests_per_s']:.1f} | "
            f"{r['latency_ms']:.1f} | {batch} | {f'{ratio:.2f}x' if ratio else ''} |"
        )
    return "\n".join(lines)


# -- (2) the evaluation loop ---------------------------------------------------------------------
def _eval_rows(cfg: BenchServingConfig, ckpt: str) -> list[dict[str, Any]]:
    import torch

    from mopa_rl.eval.protocol import episode_plan
    from mopa_rl.eval.runner import PolicySpec, run_episodes_parallel
    from mopa_rl.serving import ServerOptions

    plan = episode_plan([cfg.skill], 1, cfg.episodes)
    spec = PolicySpec("checkpoint", ckpt)
    if cfg.threads:  # the served copy's threads (the workers take cores // workers each)
        torch.set_num_threads(cfg.threads)
    rows = []
    for workers in cfg.workers:
        outcomes = {}
        for mode in ("local", "server"):
            server = None
            if mode == "server":
                server = ServerOptions(max_batch_size=cfg.max_batch_size, device=cfg.device)
            t0 = time.perf_counter()
            res = run_episodes_parallel(
                plan, spec, workers=workers, max_steps=cfg.max_steps, server=server
            )
            wall = time.perf_counter() - t0
            outcomes[mode] = res
            steps = sum(r.steps for r in res)
            rows.append({"workers": workers, "mode": mode, "episodes_per_s": len(res) / wall,
                         "steps_per_s": steps / wall, "wall_s": wall,
                         "episodes": [[r.seed, r.success, r.steps, r.ret] for r in res]})  # fmt: skip
        pairs = list(zip(outcomes["local"], outcomes["server"], strict=True))
        rows[-1]["same_outcomes"] = all(
            a.success == b.success and a.steps == b.steps for a, b in pairs
        )
        rows[-1]["max_return_diff"] = max(abs(a.ret - b.ret) for a, b in pairs)
    return rows


def _eval_table(rows: list[dict[str, Any]], cfg: BenchServingConfig) -> str:
    lines = [
        f"Evaluation loop, {cfg.skill}, {cfg.episodes} held-out episodes of at most "
        f"{cfg.max_steps} steps (wall time includes worker start-up and loading):",
        "",
        "| workers | inference | episodes/s | env steps/s | wall (s) | same successes and steps "
        "| largest return difference |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        same = {True: "yes", False: "no"}.get(r.get("same_outcomes"), "")
        diff = f"{r['max_return_diff']:.2g}" if "max_return_diff" in r else ""
        lines.append(
            f"| {r['workers']} | {r['mode']} | {r['episodes_per_s']:.2f} | "
            f"{r['steps_per_s']:.1f} | {r['wall_s']:.1f} | {same} | {diff} |"
        )
    return "\n".join(lines)


def _checkpoint(cfg: BenchServingConfig, tmp: str) -> str:
    if cfg.checkpoint is not None:
        from mopa_rl.checkpoints import resolve

        return str(resolve(cfg.checkpoint))
    import torch

    from mopa_rl.models import PolicyConfig, make_policy

    torch.manual_seed(0)
    make_policy(PolicyConfig()).save(tmp)
    return tmp


@hydra.main(version_base="1.3", config_path="../../configs", config_name="bench_serving")
def main(dcfg: Any) -> None:
    from mopa_rl.online.collection import usable_cpus

    cfg: BenchServingConfig = OmegaConf.to_object(dcfg)
    unknown = sorted(set(cfg.parts) - {"policy", "eval"})
    if unknown:
        raise ValueError(f"parts: unknown {unknown}; expected some of ['policy', 'eval']")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = _checkpoint(cfg, tmp)
        if "policy" in cfg.parts:
            rows = [_policy_row(cfg, ckpt, w, m) for w in cfg.workers for m in ("local", "server")]
            text = _policy_table(rows, cfg, usable_cpus())
            print(text)
            (out / "bench_serving.md").write_text(text + "\n")
            (out / "bench_serving.json").write_text(json.dumps(rows, indent=2))
        if "eval" in cfg.parts:
            rows = _eval_rows(cfg, ckpt)
            text = _eval_table(rows, cfg)
            print(text)
            (out / "bench_serving_eval.md").write_text(text + "\n")
            (out / "bench_serving_eval.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
