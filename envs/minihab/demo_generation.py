"""Generate MiniHAB demonstrations with the privileged scripted demonstrators, in worker processes,
resumably.

Per skill, seeds ``seed, seed + 1, ...`` (offsets into :data:`mopa_rl.splits.DEMO_SEEDS`) are tried
in order until ``episodes_per_skill`` episodes are kept: the successful ones, plus (DART noise with
``keep_failed``) noised episodes that failed. They are written in seed order (so the files do not
depend on the number of workers) through :class:`mopa_rl.data.MSHABTrajectoryWriter` to
``out/<skill>.h5`` + ``.json``; each episode's json record says whether it was ``noisy``.

Crash safety: the writer commits every ``commit_every`` successful episodes (a kill loses at most
those); right after each commit ``out/<skill>.progress.json`` records the failed seeds, written
atomically. A rerun skips the committed successes and recorded failures and continues; a finished
skill is skipped. ``out/summary.json`` lists per skill the attempted, successful and failed seeds.
"""

from __future__ import annotations

import json
import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mopa_rl.data.mshab_writer import MSHABTrajectoryWriter
from mopa_rl.splits import demo_seeds

from ..registration import plain_env_id
from .noise import DemoNoise
from .recording import EpisodeRecord, env_info, make_recording_env, record_episode
from .suites import SKILLS

__all__ = ["DemoJob", "generate_demos"]


@dataclass(frozen=True)
class DemoJob:
    """What to generate (see :func:`generate_demos`)."""

    skills: tuple[str, ...]
    episodes_per_skill: int
    seed: int
    out: Path
    workers: int = 1
    obs_mode: str = "rgb"
    render_backend: str = "cpu"
    image_size: int | None = None
    commit_every: int = 10
    max_attempts_factor: float = 2.0
    progress: bool = True
    noise: DemoNoise | None = None
    robot_mesh_keep: float | None = None


# -- worker side (module level: spawned workers import this module) ------------------------------
_WORKER: dict[str, Any] = {}


def _init_worker(
    obs_mode: str,
    render_backend: str,
    image_size: int | None,
    noise: DemoNoise | None = None,
    robot_mesh_keep: float | None = None,
) -> None:
    import torch

    torch.set_num_threads(1)  # one simulation per core; extra threads only contend
    _WORKER.update(
        settings=(obs_mode, render_backend, image_size, robot_mesh_keep),
        skill=None,
        env=None,
        noise=noise,
    )


def _worker_episode(skill: str, seed: int) -> EpisodeRecord:
    from .demonstrators import make_demonstrator

    if _WORKER.get("skill") != skill:  # one env per worker: close the previous skill's
        if _WORKER.get("env") is not None:
            _WORKER["env"].close()
        env = make_recording_env(skill, *_WORKER["settings"])
        _WORKER.update(skill=skill, env=env, demonstrator=make_demonstrator(env))
    return record_episode(_WORKER["env"], _WORKER["demonstrator"], seed, _WORKER["noise"])


class _Runner:
    """Runs episodes in ``workers`` spawned processes, or inline for one worker."""

    def __init__(self, job: DemoJob) -> None:
        args = (job.obs_mode, job.render_backend, job.image_size, job.noise, job.robot_mesh_keep)
        self.pool = None
        if job.workers > 1:
            self.pool = ProcessPoolExecutor(
                job.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=args,
            )
        else:
            _init_worker(*args)

    def submit(self, skill: str, seed: int) -> Future:
        if self.pool is not None:
            return self.pool.submit(_worker_episode, skill, seed)
        future: Future = Future()
        future.set_result(_worker_episode(skill, seed))
        return future

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
        elif _WORKER.get("env") is not None:
            _WORKER["env"].close()
            _WORKER.update(skill=None, env=None)


# -- bookkeeping -------------------------------------------------------------------------------
def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    tmp.replace(path)


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {}


@dataclass
class _SkillState:
    """Seeds by outcome: ``successful`` and ``kept_failed`` are in the file, ``failed`` not."""

    skill: str
    successful: list[int]
    failed: list[int]
    kept_failed: list[int]
    noisy: list[int]

    @property
    def attempted(self) -> set[int]:
        return set(self.successful) | set(self.failed) | set(self.kept_failed)

    @property
    def kept(self) -> int:
        return len(self.successful) + len(self.kept_failed)

    def summary(self) -> dict[str, Any]:
        return {
            "attempted": len(self.attempted),
            "successful": len(self.successful),
            "kept": self.kept,
            "seeds": sorted(self.successful),
            "failed_seeds": sorted(self.failed),
            "kept_failed_seeds": sorted(self.kept_failed),
            "noisy_episodes": len(self.noisy),
            "noisy_failed_kept": len(self.kept_failed),
            "noisy_failed_dropped": len(set(self.failed) & set(self.noisy)),
        }


def _candidate_seeds(job: DemoJob, done: set[int]) -> Iterator[int]:
    limit = int(job.episodes_per_skill * job.max_attempts_factor) + 10
    for seed in demo_seeds(job.seed, limit):
        if seed not in done:
            yield seed


def _stored_env_info(path: Path, info: dict[str, Any]) -> dict[str, Any]:
    """The ``env_info`` a resumed or appended file already holds when it differs from ``info`` only
    in the spelling of the env id (files written before ids carried ``mopa_rl.envs.registration:``);
    else ``info`` (the writer then checks it against the file)."""
    parts = path.with_name(path.stem + ".parts") / "header.json"
    header = _read_json(path.with_suffix(".json")) or _read_json(parts)
    stored = header.get("env_info")
    if not stored or plain_env_id(stored.get("env_id", "")) != plain_env_id(info["env_id"]):
        return info
    return stored if {**stored, "env_id": info["env_id"]} == info else info


def _run_skill(job: DemoJob, runner: _Runner, skill: str) -> _SkillState:
    info = env_info(skill, job.obs_mode, job.render_backend, job.image_size, job.robot_mesh_keep)
    info = _stored_env_info(job.out / f"{skill}.h5", json.loads(json.dumps(info)))
    progress_path = job.out / f"{skill}.progress.json"
    # commit_every is handled here (commit, then record the failures): never by the writer itself.
    with MSHABTrajectoryWriter(job.out / f"{skill}.h5", info, commit_every=2**62) as writer:
        progress = _read_json(progress_path)
        written = writer.episodes
        state = _SkillState(
            skill,
            successful=[int(e["episode_seed"]) for e in written if e.get("success", True)],
            failed=[int(s) for s in progress.get("failed_seeds", [])],
            kept_failed=[int(e["episode_seed"]) for e in written if not e.get("success", True)],
            noisy=[int(s) for s in progress.get("noisy_seeds", [])],
        )
        need = job.episodes_per_skill - state.kept
        if need > 0:
            _collect(job, runner, writer, state, progress_path, need)
        writer.commit()
        _write_json(progress_path, _progress(state))
    return state


def _progress(state: _SkillState) -> dict[str, Any]:
    """What a rerun needs besides the file itself: the seeds that were tried and not written."""
    return {**state.summary(), "noisy_seeds": sorted(state.noisy)}


def _collect(
    job: DemoJob,
    runner: _Runner,
    writer: MSHABTrajectoryWriter,
    state: _SkillState,
    progress_path: Path,
    need: int,
) -> None:
    """Run seeds in order on the workers; write successes in seed order until ``need`` more are
    written. Up to two episodes per worker are in flight, so a long episode does not idle the
    other workers while it blocks the in-order write."""
    from tqdm import tqdm

    seeds = _candidate_seeds(job, state.attempted)
    order: list[int] = []  # submitted seeds not yet written, ascending
    running: dict[Future, int] = {}
    finished: dict[int, EpisodeRecord] = {}
    keep_failed = job.noise is not None and job.noise.keep_failed
    bar = tqdm(
        total=job.episodes_per_skill,
        initial=state.kept,
        desc=state.skill,
        unit="ep",
        disable=not job.progress,
    )
    written = 0
    try:
        while written < need:
            ahead = 1 if job.workers == 1 else 2 * job.workers
            while len(order) < min(ahead, need - written + job.workers - 1):
                seed = next(seeds, None)
                if seed is None:
                    break
                order.append(seed)
                running[runner.submit(state.skill, seed)] = seed
            if not order:
                break  # out of seeds: max_attempts_factor reached
            if order[0] not in finished:
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    finished[running.pop(future)] = future.result()
                continue
            record = finished.pop(order.pop(0))
            if record.noisy:
                state.noisy.append(record.seed)
            if record.success or (record.noisy and keep_failed):
                writer.add_episode(
                    **record.writer_kwargs,
                    episode_seed=record.seed,
                    instruction=SKILLS[state.skill].instruction,
                    demonstrator="MiniHABDemonstrator",
                    noisy=record.noisy,
                )
                (state.successful if record.success else state.kept_failed).append(record.seed)
                written += 1
                bar.update(1)
                if written % job.commit_every == 0:
                    writer.commit()
                    _write_json(progress_path, _progress(state))
            else:
                state.failed.append(record.seed)
            bar.set_postfix(attempted=len(state.attempted), failed=len(state.failed))
    finally:
        for future in running:
            future.cancel()
        bar.close()


def generate_demos(job: DemoJob) -> dict[str, Any]:
    """Generate ``job`` and return the summary that is also written to ``out/summary.json``."""
    job.out.mkdir(parents=True, exist_ok=True)
    summary_path = job.out / "summary.json"
    summary = _read_json(summary_path)
    runner = _Runner(job)
    try:
        for skill in job.skills:
            state = _run_skill(job, runner, skill)
            summary[skill] = {**state.summary(), "wanted": job.episodes_per_skill}
            if job.noise is not None:
                summary[skill]["noise"] = asdict(job.noise)
            _write_json(summary_path, summary)
    finally:
        runner.close()
    return summary
