"""Generate MiniHAB demonstrations with the privileged scripted demonstrators, in the MS-HAB
trajectory format.

    python scripts/make_demos.py suite=MiniHAB-SetTable episodes_per_skill=N seed=S out=DIR workers=W
    python scripts/make_demos.py skill=MiniHAB-PickApple-v0 episodes_per_skill=10 out=DIR
    python scripts/make_demos.py ... obs_mode=state                       # no cameras: fast
    python scripts/make_demos.py ... noise.arm=0.1 noise.base=0.1 noise.episodes=0.5   # DART

Writes ``DIR/<skill>.h5`` + ``DIR/<skill>.json`` per skill (successful episodes only) and
``DIR/summary.json`` (per skill: attempted, successful, the seeds). Seeds ``S, S + 1, ...`` come
from the demonstration split (:mod:`mopa_rl.splits`). A killed run leaves no corrupt file; running
the same command again continues where it stopped (see :mod:`mopa_rl.envs.minihab.demo_generation`).

``noise.*`` injects DART noise (:mod:`mopa_rl.envs.minihab.noise`): the executed action is the
demonstrator's plus Gaussian noise (std per group: arm, gripper, torso, base), the recorded label
its clean action; the executed actions are kept as ``traj_<i>/executed_actions``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from mopa_rl.envs.minihab.noise import DemoNoise


@dataclass
class MakeDemosConfig:
    suite: str = "MiniHAB-SetTable"
    """Suite whose skills to generate (ignored when ``skill`` is set)."""
    skill: str | None = None
    """One env id instead of a suite, e.g. MiniHAB-PickApple-v0."""
    episodes_per_skill: int = 10
    """Successful episodes wanted per skill."""
    seed: int = 0
    """First demonstration seed (an offset into mopa_rl.splits.DEMO_SEEDS)."""
    out: str = "demos/minihab"
    """Output folder."""
    workers: int = 1
    """Worker processes (1 runs inline)."""
    obs_mode: str = "rgb"
    """rgb | rgbd | state (state: no cameras recorded, for state-only policies; much faster)."""
    render_backend: str = "auto"
    """auto | cpu | gpu."""
    image_size: int | None = None
    """Camera resolution; None keeps Fetch's 128."""
    robot_mesh_keep: float | None = None
    """Record the cameras with the robot rendered from decimated meshes (this share of their
    triangles, e.g. 0.25: about 2x faster rendering; docs/results.md); null: original meshes."""
    commit_every: int = 10
    """Episodes per durable commit (what a kill can lose at most)."""
    max_attempts_factor: float = 2.0
    """Give up a skill after this many attempts per wanted episode (plus 10)."""
    progress: bool = True
    """Show progress bars."""
    noise: DemoNoise = field(default_factory=DemoNoise)
    """DART noise on the executed actions (all stds 0: clean demos)."""


ConfigStore.instance().store(name="make_demos_schema", node=MakeDemosConfig)


def _job(cfg: MakeDemosConfig) -> Any:
    from mopa_rl.envs import resolve_backends
    from mopa_rl.envs.minihab import SKILLS, suite_skills
    from mopa_rl.envs.minihab.demo_generation import DemoJob

    if cfg.skill is not None and cfg.skill not in SKILLS:
        raise KeyError(f"skill={cfg.skill!r} is not a MiniHAB env id; known: {sorted(SKILLS)}")
    if cfg.obs_mode not in ("rgb", "rgbd", "state"):
        raise ValueError(f"obs_mode must be rgb, rgbd or state, got {cfg.obs_mode!r}")
    if cfg.episodes_per_skill < 1 or cfg.workers < 1 or cfg.commit_every < 1:
        raise ValueError(
            "episodes_per_skill, workers and commit_every must be >= 1, got "
            f"{cfg.episodes_per_skill}, {cfg.workers}, {cfg.commit_every}"
        )
    if cfg.robot_mesh_keep is not None and cfg.obs_mode == "state":
        raise ValueError("robot_mesh_keep changes rendered images only: use obs_mode=rgb or rgbd")
    skills = (cfg.skill,) if cfg.skill is not None else suite_skills(cfg.suite)
    return DemoJob(
        skills=tuple(skills),
        episodes_per_skill=cfg.episodes_per_skill,
        seed=cfg.seed,
        out=Path(cfg.out),
        workers=cfg.workers,
        obs_mode=cfg.obs_mode,
        render_backend=resolve_backends("cpu", cfg.render_backend, 1)[1],
        image_size=cfg.image_size,
        commit_every=cfg.commit_every,
        max_attempts_factor=cfg.max_attempts_factor,
        progress=cfg.progress,
        noise=cfg.noise if cfg.noise.enabled else None,
        robot_mesh_keep=cfg.robot_mesh_keep,
    )


@hydra.main(version_base="1.3", config_path="../configs", config_name="make_demos")
def main(cfg: Any) -> None:
    from mopa_rl.envs.minihab.demo_generation import generate_demos

    job = _job(OmegaConf.to_object(cfg))
    print(
        f"[make_demos] {len(job.skills)} skill(s) x {job.episodes_per_skill} episodes -> {job.out} "
        f"({job.workers} worker(s), {job.obs_mode})",
        flush=True,
    )
    t0 = time.perf_counter()
    summary = generate_demos(job)
    minutes = (time.perf_counter() - t0) / 60
    short = [s for s in job.skills if summary[s]["kept"] < job.episodes_per_skill]
    for skill in job.skills:
        s = summary[skill]
        kept = f", {s['noisy_failed_kept']} failed noisy episode(s) kept" if job.noise else ""
        print(f"[make_demos] {skill}: {s['successful']}/{s['attempted']} successful{kept}")
    print(f"[make_demos] done in {minutes:.1f} min; summary: {job.out / 'summary.json'}")
    if short:
        print(f"[make_demos] fewer episodes than wanted for {short} (max_attempts_factor reached)")
        sys.exit(1)


if __name__ == "__main__":
    main()
