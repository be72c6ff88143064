"""RL collectors: TorchRL collectors over :class:`~mopa_rl.rl.env.RLEnvFactory` workers.

Unlike DAgger's (complete episodes), an RL batch is a fixed number of decisions; episodes cross
batch boundaries and GAE bootstraps the unfinished ones from the critic. The env slots are those
of :func:`mopa_rl.online.collection.worker_factories` (online-split seeds, the suite's info keys,
several skills per worker played in turn), made with the normalized dense reward, rendering on
demand and no demonstrator labels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch.multiprocessing as mp
from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.weight_update import SharedMemWeightSyncScheme

from mopa_rl.online.collection import WorkerEnvFactory, worker_factories

from .env import ChunkStep, SkillReward

__all__ = ["RLWorkerFactory", "batch_stats", "make_rl_collector"]


@dataclass(frozen=True)
class RLWorkerFactory:
    """One worker's env: its slots (cycled), then the per-step reward and the chunk step."""

    worker: WorkerEnvFactory
    gamma: float
    reward: str
    success_bonus: float

    def __call__(self) -> Any:
        env = self.worker()
        from torchrl.envs import TransformedEnv

        if not isinstance(env, TransformedEnv):
            env = TransformedEnv(env)
        env.append_transform(SkillReward(self.reward, self.gamma, self.success_bonus))
        env.append_transform(ChunkStep(self.gamma))
        return env


def make_rl_collector(
    skills: list[str],
    policy: Any,
    *,
    decisions: int,
    obs_mode: str,
    gamma: float,
    reward: str,
    success_bonus: float,
    max_steps: int,
    seed: int,
    kind: str = "sync",
    workers: int | None = None,
    workers_per_skill: int = 1,
    robot_mesh_keep: float | None = None,
    ray_address: str | None = None,
) -> Any:
    """A collector yielding ``decisions`` decisions per batch, forever (see the module doc)."""
    if kind not in ("single", "sync", "ray"):
        raise ValueError(f"collector must be single|sync|ray, got {kind!r}")
    if kind == "ray" and workers is None:
        workers = len(skills) * workers_per_skill
    slots = worker_factories(
        skills,
        workers_per_skill=workers_per_skill,
        workers=workers,
        seed=seed,
        obs_mode=obs_mode,
        max_steps=max_steps,
        label=False,
        single=kind == "single",
        robot_mesh_keep=robot_mesh_keep,
        reward_mode="normalized_dense",
        render_on_demand=True,
    )
    factories = [RLWorkerFactory(w, gamma, reward, success_bonus) for w in slots]
    per_worker = -(-decisions // len(factories))
    if kind == "single":
        return Collector(factories[0], policy=policy, frames_per_batch=decisions, total_frames=-1)
    if kind == "ray":  # sync Ray splits frames_per_batch across its actors
        return _ray(factories, policy, per_worker * len(factories), ray_address)
    mp.set_sharing_strategy("file_system")  # as DAgger's collectors (restricted fd passing)
    return MultiSyncCollector(
        factories,
        policy=policy,
        frames_per_batch=per_worker * len(factories),
        total_frames=-1,
        cat_results="stack",
        weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
    )


def _ray(factories: list[Any], policy: Any, frames: int, address: str | None) -> Any:
    try:
        from torchrl.collectors.distributed import RayCollector
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("collector=ray needs Ray: pip install -e '.[ray]'") from err
    import ray

    init: dict[str, Any] | None = {"address": address} if address else {"num_cpus": len(factories)}
    if init is not None:
        init["include_dashboard"] = False
    if ray.is_initialized():
        init = None
    return RayCollector(
        factories,
        policy=policy,
        frames_per_batch=frames,
        total_frames=2**62,
        sync=True,
        ray_init_config=init,
        remote_configs={"num_cpus": 1, "num_gpus": 0},
        num_collectors=len(factories),
    )


def batch_stats(data: TensorDictBase) -> dict[str, float]:
    """What one batch saw: decisions, finished episodes, their success rate and decision reward."""
    done = data.get(("next", "done")).reshape(-1)
    success = data.get(("next", "success")).reshape(-1)
    reward = data.get(("next", "reward")).reshape(-1)
    episodes = int(done.sum())
    return {
        "decisions": float(done.numel()),
        "episodes": float(episodes),
        "episode_success": float(success[done].float().mean()) if episodes else float("nan"),
        "reward_per_decision": float(reward.mean()),
    }
