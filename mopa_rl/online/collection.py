"""Rollout collection with TorchRL collectors over MiniHAB skills.

A suite has ``skills x workers_per_skill`` env *slots*, each a CPU simulation of one skill wrapped
with ``InitTracker`` (the chunk executor replans at resets) and ``DemonstratorLabel`` (the
demonstrator's action for every visited state, computed next to the simulator). They are dealt round robin to
``workers`` worker processes (default: one per usable CPU core, at most one per slot); a worker
with several slots plays them episode by episode (:class:`~mopa_rl.envs.SkillCycleEnv`). Every
env is built with the suite's info key set (:func:`mopa_rl.envs.minihab.info_keys.info_keys_for`),
so Pick, Place and Open/Close workers have identical specs and their outputs stack. The
collectors yield *complete* trajectories (``trajs_per_batch``, ``traj_format="cat"``);
:func:`split_trajectories` cuts them into episodes. Episode seeds are drawn from the online split
(:mod:`mopa_rl.splits`), so online rollouts never replay a demonstration or evaluation episode.

On a GPU machine the same code runs with one batched env per skill (``num_envs`` sub-envs).
Learner weights reach the workers with TorchRL's weight-update mechanism
(``collector.update_policy_weights_(policy)``), never through files.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.multiprocessing as mp
from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.weight_update import SharedMemWeightSyncScheme

from mopa_rl.splits import ONLINE_SEEDS

__all__ = [
    "EnvFactory",
    "Trajectory",
    "WorkerEnvFactory",
    "default_workers",
    "make_collector",
    "split_trajectories",
    "usable_cpus",
    "worker_factories",
]


@dataclass(frozen=True)
class EnvFactory:
    """Picklable constructor of one env slot (spawned processes re-import it; hashable, as
    ``ParallelEnv`` compares its factories)."""

    skill: str
    seed: int
    obs_mode: str = "rgb"
    max_steps: int = 200
    label: bool = True
    num_envs: int = 1
    coach: bool = False
    info_keys: tuple[tuple[str, torch.dtype], ...] | None = None
    """The ``("info", ...)`` entries as ``(name, dtype)`` pairs (null: the skill's own)."""
    robot_mesh_keep: float | None = None
    """Render the robot from decimated meshes (:func:`mopa_rl.envs.make_env`); null: original."""
    label_horizon: int = 1
    """Also label each state with the demonstrator's next ``label_horizon`` actions from it
    (chunk-consistent labels, played in a twin env); 1: one-step labels only."""
    reward_mode: str | None = None
    """ManiSkill reward mode (null: the task's default, MiniHAB's normalized dense reward)."""
    render_on_demand: bool = False
    """Render the cameras only on steps whose input says ``"observe_next"``."""

    def __call__(self) -> Any:
        from torchrl.envs import Compose, InitTracker, TransformedEnv

        from mopa_rl.envs import make_env

        env = make_env(
            self.skill,
            num_envs=self.num_envs,
            obs_mode=self.obs_mode,
            max_episode_steps=self.max_steps,
            seed=self.seed,
            seed_range=(ONLINE_SEEDS.start, ONLINE_SEEDS.stop),
            info_keys=None if self.info_keys is None else dict(self.info_keys),
            robot_mesh_keep=self.robot_mesh_keep if self.obs_mode != "state" else None,
            reward_mode=self.reward_mode,
            render_on_demand=self.render_on_demand and self.obs_mode != "state",
        )
        transforms = [InitTracker()]
        if self.label:
            from mopa_rl.envs.minihab.demonstrator_label import DemonstratorLabel

            transforms.append(DemonstratorLabel(coach=self.coach, horizon=self.label_horizon))
        return TransformedEnv(env, Compose(*transforms))


@dataclass(frozen=True)
class WorkerEnvFactory:
    """The env of one worker process: its slot's env, or with several slots a
    :class:`~mopa_rl.envs.SkillCycleEnv` that plays them episode by episode."""

    slots: tuple[EnvFactory, ...]

    def __call__(self) -> Any:
        if len(self.slots) == 1:
            return self.slots[0]()
        from mopa_rl.envs import SkillCycleEnv

        return SkillCycleEnv([slot() for slot in self.slots])


def usable_cpus() -> int:
    """CPU cores this process may run on (its affinity mask, e.g. under taskset or a container
    limit; ``os.cpu_count()`` where the platform has no affinity)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1


def default_workers(slots: int) -> int:
    """Worker processes for ``slots`` env slots: one per usable core, never more than slots (a
    CPU simulation keeps one core busy; more processes than cores only take turns)."""
    return max(1, min(slots, usable_cpus()))


def make_collector(
    skills: Sequence[str],
    policy: Any,
    *,
    episodes: int,
    workers_per_skill: int = 1,
    seed: int = 0,
    kind: str = "sync",
    obs_mode: str = "rgb",
    max_steps: int = 200,
    label: bool = True,
    frames_per_batch: int = 50,
    ray_address: str | None = None,
    coach: bool = False,
    workers: int | None = None,
    robot_mesh_keep: float | None = None,
    label_horizon: int = 1,
) -> Any:
    """A collector yielding batches of ``episodes`` complete trajectories, forever.

    Args:
        skills: env ids; each gets ``workers_per_skill`` env slots.
        policy: the acting module (e.g. :class:`~mopa_rl.online.mixture.MixturePolicy`).
        seed: offsets the slots' episode-seed generators (slot ``i`` uses ``seed + i``).
        kind: ``"sync"`` (MultiSyncCollector), ``"async"`` (MultiAsyncCollector), ``"single"``
            (Collector in this process: one worker, cycling through every slot) or ``"ray"``
            (TorchRL's RayCollector: one Ray actor per worker, on this machine or on a Ray
            cluster; needs the ``ray`` extra).
        frames_per_batch: polling granularity of the workers (frames between hand-offs).
        ray_address: ``kind="ray"``: an existing cluster (``"auto"`` or ``"HOST:6379"``; null:
            start a local one with one CPU per worker).
        coach: label (and, where the mixture picks the demonstrator, act) with the coaching
            demonstrator.
        workers: worker processes; the slots are dealt to them round robin and a worker with
            several plays them in turn, episode by episode. ``None``: :func:`default_workers`
            (one per usable core, at most one per slot); with ``kind="ray"`` one per slot (the
            cluster's cores are not this machine's).
        robot_mesh_keep: render the robot from decimated meshes (about 2x cheaper cameras).
        label_horizon: with ``label``, also the demonstrator's next ``label_horizon`` actions
            from every visited state (``"demonstrator_chunk"``; 1: one-step labels only).
    """
    if kind in ("sync", "async"):
        # Spawned workers receive the policy's storages; the default file-descriptor strategy
        # fails on machines whose fd passing is restricted ("unable to resize file ... (22)").
        mp.set_sharing_strategy("file_system")
    if workers is None and kind == "ray":
        workers = len(skills) * workers_per_skill  # the cluster's cores are not this machine's
    factories = worker_factories(
        skills,
        workers_per_skill=workers_per_skill,
        workers=workers,
        seed=seed,
        obs_mode=obs_mode,
        max_steps=max_steps,
        label=label,
        coach=coach,
        single=kind == "single",
        robot_mesh_keep=robot_mesh_keep,
        label_horizon=label_horizon,
    )
    if kind == "ray":
        return _ray_collector(factories, policy, episodes, frames_per_batch, ray_address)
    common = dict(
        policy=policy,
        frames_per_batch=frames_per_batch,
        total_frames=-1,
        trajs_per_batch=episodes,
        traj_format="cat",
        # No preallocated output buffer: TorchRL fills it with update_, which leaves non-tensor
        # leaves at their first values, so a worker cycling through skills would report the
        # first batch's instruction for every later frame at the same position (the episodes
        # of a suite then get other skills' instructions and DAgger never sees some skills).
        use_buffers=False,
    )
    if kind == "single":
        return Collector(factories[0], **common)
    # atomic: workers act with a private copy that changes only on update_policy_weights_().
    schemes = {"policy": SharedMemWeightSyncScheme(atomic=True)}
    if kind == "sync":
        return MultiSyncCollector(factories, weight_sync_schemes=schemes, **common)
    if kind == "async":
        return MultiAsyncCollector(factories, weight_sync_schemes=schemes, **common)
    raise ValueError(f"collector kind must be single|sync|async|ray, got {kind!r}")


def worker_factories(
    skills: Sequence[str],
    *,
    workers_per_skill: int = 1,
    workers: int | None = None,
    seed: int = 0,
    obs_mode: str = "rgb",
    max_steps: int = 200,
    label: bool = True,
    coach: bool = False,
    single: bool = False,
    robot_mesh_keep: float | None = None,
    label_horizon: int = 1,
    reward_mode: str | None = None,
    render_on_demand: bool = False,
) -> list[WorkerEnvFactory]:
    """One env factory per worker process: the ``skills x workers_per_skill`` slots dealt round
    robin (worker ``w`` gets slots ``w, w + workers, ...``), each slot with its own episode seed
    and the suite's info key set. ``single``: one worker with every slot (``workers`` must be
    1 or ``None``). ``reward_mode`` / ``render_on_demand``: the slots' (:class:`EnvFactory`)."""
    from mopa_rl.envs.minihab.info_keys import info_keys_for

    if workers_per_skill < 1:
        raise ValueError(f"workers_per_skill must be >= 1, got {workers_per_skill}")
    info_keys = tuple(info_keys_for(skills).items())
    slots = [
        EnvFactory(
            skill,
            seed + i * len(skills) + j,
            obs_mode,
            max_steps,
            label,
            coach=coach,
            info_keys=info_keys,
            robot_mesh_keep=robot_mesh_keep,
            label_horizon=label_horizon,
            reward_mode=reward_mode,
            render_on_demand=render_on_demand,
        )
        for i in range(workers_per_skill)
        for j, skill in enumerate(skills)
    ]
    if single:
        if workers not in (None, 1):
            raise ValueError(
                f"kind='single' runs one worker in this process, got workers={workers}"
            )
        workers = 1
    n = default_workers(len(slots)) if workers is None else workers
    if not 1 <= n <= len(slots):
        raise ValueError(
            f"workers must be in [1, {len(slots)}] (each worker plays at least one of the "
            f"{len(slots)} env slots, skills x workers_per_skill), got {workers}"
        )
    return [WorkerEnvFactory(tuple(slots[w::n])) for w in range(n)]


def _ray_collector(
    factories: list[WorkerEnvFactory],
    policy: Any,
    episodes: int,
    frames_per_batch: int,
    address: str | None,
) -> Any:
    try:
        from torchrl.collectors.distributed import RayCollector
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("kind='ray' needs Ray: pip install -e '.[ray]'") from err
    import ray

    init = {"address": address} if address else {"num_cpus": len(factories)}
    init["include_dashboard"] = False
    if ray.is_initialized():
        init = None  # the caller already joined a cluster
    return RayCollector(
        factories,
        policy=policy,
        frames_per_batch=frames_per_batch,
        total_frames=2**62,  # RayCollector stops at total_frames; -1 would yield nothing
        # Each actor assembles complete episodes; a batch holds one group per actor.
        trajs_per_batch=max(1, -(-episodes // len(factories))),
        collector_kwargs={"traj_format": "cat", "use_buffers": False},  # see make_collector
        sync=True,
        ray_init_config=init,
        remote_configs={"num_cpus": 1, "num_gpus": 0},
        num_collectors=len(factories),
    )


@dataclass
class Trajectory:
    """One complete episode: ``data`` has batch ``(T,)`` (root = the visited states)."""

    data: TensorDictBase
    instruction: str
    seed: int
    success: bool

    @property
    def length(self) -> int:
        return int(self.data.shape[0])


def split_trajectories(batch: TensorDictBase) -> list[Trajectory]:
    """Episodes of a ``traj_format="cat"`` batch, in order of appearance.

    A batch of shape ``(T,)`` (multiprocess collectors) or ``(workers, T)`` (Ray: each row one
    actor's episodes, numbered per actor) is cut where the trajectory id changes.
    """
    rows = [batch.reshape(-1)] if batch.ndim <= 1 else [row.reshape(-1) for row in batch.unbind(0)]
    out: list[Trajectory] = []
    for flat in rows:
        ids = flat.get(("collector", "traj_ids")).reshape(-1)
        boundaries = torch.nonzero(ids[1:] != ids[:-1]).flatten().add(1).tolist()
        for start, stop in zip([0, *boundaries], [*boundaries, len(ids)], strict=True):
            out.append(_trajectory(flat[start:stop]))
    return out


def _trajectory(data: TensorDictBase) -> Trajectory:
    instruction = data[0].get("language_instruction")
    instruction = getattr(instruction, "data", instruction)  # NonTensorData -> str
    return Trajectory(
        data=data,
        instruction=str(instruction),
        seed=int(data.get("episode_seed")[0]),
        success=bool(data.get(("next", "success")).any()),
    )
