"""Running evaluation episodes: held-out seeds, chunk execution, parallel worker processes.

Each episode is reset with its own seed (from :mod:`mopa_rl.splits`, disjoint from every demo
seed), runs at most ``max_steps`` control steps, and counts as a success when the task reports
``success`` at any step (MS-HAB's subtasks end an episode on success). The MoPA policy samples a
chunk of H = 4 actions, executes the first ``n_exec`` = 2, then replans
(:func:`mopa_rl.models.make_chunk_executor`); its sampling noise is seeded per episode, so an
evaluation is reproducible end to end.

Episodes are spread over worker processes (one CPU simulation each); each worker loads the policy
once from the checkpoint directory, or, with ``server=ServerOptions(...)``, one copy in this
process (on the GPU where there is one) serves every worker in batches through TorchRL's inference
server (:mod:`mopa_rl.serving.batched`); the noise is drawn per episode in the worker either way,
so both give the same actions up to the float rounding of batched kernels (about 1e-7). The cameras are rendered only where something reads them: a
policy that reads no image (the state-only baseline) and the privileged demonstrators run in state
mode unless the episode is filmed, and a camera policy's env renders only the observations the
chunk executor replans from (``render_on_demand``; filmed episodes render every step).

Every success check the task reports is followed through each episode (:mod:`.breakdown`), so the
report says where episodes fail, not only how often.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.envs.utils import step_mdp

from mopa_rl import keys
from mopa_rl.checkpoints import load_trained_policy
from mopa_rl.deprecation import renamed
from mopa_rl.media import save_video, side_by_side
from mopa_rl.models import make_chunk_executor
from mopa_rl.serving import ServedPolicy, ServerOptions, default_device, serve_policy

from .breakdown import CheckTracker
from .report import EpisodeResult

__all__ = ["EpisodeSpec", "PolicySpec", "run_episodes", "run_episodes_parallel"]


#: ``before_step(spec, t, env, td)`` of :func:`run_episodes`.
BeforeStep = Callable[["EpisodeSpec", int, Any, Any], None]


@dataclass(frozen=True)
class EpisodeSpec:
    skill: str
    run: int
    seed: int
    video: bool = False


@dataclass(frozen=True)
class PolicySpec:
    """What a worker should act with: ``kind`` is ``"checkpoint"`` (``path``) or ``"demonstrator"``.

    ``demonstrator_dims`` / ``demonstrator_prob`` make a checkpoint a diagnostic hybrid: the
    demonstrator's values on those whole-body action dims every step, and the demonstrator's whole
    action with probability ``demonstrator_prob`` per step (seeded per episode). They show which
    part of the action the learner gets wrong; a hybrid row is not the policy's score.
    ``kind="expert"``, the demonstrator's old name, still works (with a warning).
    """

    kind: str
    path: str | None = None
    ema: bool = True
    n_exec: int | None = None
    demonstrator_dims: tuple[int, ...] = ()
    demonstrator_prob: float = 0.0
    noise_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.kind == "expert":  # the demonstrator's old name
            renamed('PolicySpec("expert")', 'PolicySpec("demonstrator")')
            object.__setattr__(self, "kind", "demonstrator")

    @property
    def assisted(self) -> bool:
        return bool(self.demonstrator_dims) or self.demonstrator_prob > 0


# -- acting -----------------------------------------------------------------------------------
def _load_actor(spec: PolicySpec, device: str) -> Any:
    if spec.kind != "checkpoint":
        return None
    policy = load_trained_policy(spec.path, ema=spec.ema, device=device)
    policy.noise_scale = spec.noise_scale
    return policy


def check_policy_fits_env(policy: Any, env: Any) -> None:
    """A policy of another robot than the env's fails here, naming both, not deep in a step.

    Raises:
        ValueError: the whole-body action names differ, or a camera the policy reads is not one
            the env renders (e.g. a ``mopa_dual_arm`` checkpoint in a Fetch simulation).
    """
    emb, env_emb = getattr(policy, "embodiment", None), getattr(env, "embodiment", None)
    if emb is None or env_emb is None:  # a wrapper that does not say (served copies): not checked
        return
    if tuple(emb.action_names) != tuple(env_emb.action_names):
        raise ValueError(
            f"the policy acts for embodiment {emb.name!r} ({emb.action_dim}-D actions) but env "
            f"{getattr(env, 'env_id', env)!r} is {env_emb.name!r} ({env_emb.action_dim}-D); a "
            "robot without a simulator is run through the policy server (docs/robots.md)"
        )
    missing = [c for c in getattr(policy, "cameras", ()) if c not in getattr(env, "cameras", ())]
    if missing:
        raise ValueError(
            f"the policy reads camera(s) {missing} that env {getattr(env, 'env_id', env)!r} does "
            f"not render (it has {list(env.cameras)})"
        )


def _actor_for(
    env: Any, policy: Any, n_exec: int | None, assist: PolicySpec | None = None
) -> tuple[Callable[[Any], Any], Callable[[int], None]]:
    """(act(td) -> td with "action", start_episode(seed)) for the policy or the env's demonstrator
    (or, with ``assist``, the policy/demonstrator hybrid it describes)."""
    from mopa_rl.envs import make_demonstrator  # the simulator: imported only where envs are built

    if policy is None:
        demonstrator = make_demonstrator(env)
        return demonstrator, lambda seed: None
    check_policy_fits_env(policy, env)
    executor = make_chunk_executor(policy, n_exec)
    if assist is not None and assist.assisted:
        return _assisted(executor, make_demonstrator(env), policy, assist)

    def start(seed: int) -> None:
        policy.set_seed(seed)

    return executor, start


def _assisted(
    executor: Callable[[Any], Any],
    demonstrator: Callable[[Any], Any],
    policy: Any,
    spec: PolicySpec,
) -> tuple[Callable[[Any], Any], Callable[[int], None]]:
    """The hybrid of :class:`PolicySpec`: the learner plans every step as usual (its chunk
    bookkeeping is unchanged), then the demonstrator's values replace the chosen dims."""
    dims = list(spec.demonstrator_dims)
    coin = torch.Generator()

    def act(td: Any) -> Any:
        label = demonstrator(td.clone())[keys.ACTION_KEY]
        td = executor(td)
        action = td[keys.ACTION_KEY].clone()
        if dims:
            action[..., dims] = label[..., dims].to(action.dtype)
        if (
            spec.demonstrator_prob > 0
            and float(torch.rand((), generator=coin)) < spec.demonstrator_prob
        ):
            action = label.to(action.dtype).clone()
        return td.set(keys.ACTION_KEY, action)

    def start(seed: int) -> None:
        policy.set_seed(seed)
        coin.manual_seed(seed)

    return act, start


def run_episodes(
    episodes: Sequence[EpisodeSpec],
    policy: Any,
    *,
    max_steps: int = 200,
    n_exec: int | None = None,
    video_dir: str | Path | None = None,
    obs_mode: str | None = None,
    assist: PolicySpec | None = None,
    render_on_demand: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
    before_step: BeforeStep | None = None,
) -> list[EpisodeResult]:
    """Run ``episodes`` in this process with ``policy`` (a MoPA policy, or ``None`` = the
    demonstrator; ``assist``: a :class:`PolicySpec` whose ``demonstrator_dims`` /
    ``demonstrator_prob`` make it a hybrid).

    ``obs_mode`` None: ``"rgb"`` when the policy reads cameras or the episode is filmed, else
    ``"state"`` (no rendering; the simulation, and so the outcome, is the same).
    ``render_on_demand``: render only the observations the executor reads (identical outcomes).
    ``env_kwargs``: more :func:`mopa_rl.envs.make_env` arguments (e.g. ``robot_mesh_keep``).
    ``before_step(spec, t, env, td)``: called before each action with the steps taken so far
    (``t`` from 0), the :class:`~mopa_rl.envs.ManiSkillEnv` and the observation tensordict; it
    may read the simulator (:mod:`mopa_rl.eval.takeover` saves its state) but not change it."""
    from mopa_rl.envs import make_env  # the simulator: imported only where envs are built

    results: list[EpisodeResult] = []
    envs: dict[str, Any] = {}
    reads_images = policy is not None and bool(getattr(policy, "cameras", True))
    try:
        for spec in episodes:
            mode = obs_mode or ("rgb" if reads_images or spec.video else "state")
            lazy = render_on_demand and not spec.video
            if (spec.skill, mode, lazy) not in envs:
                env = make_env(
                    spec.skill,
                    obs_mode=mode,
                    render_mode="rgb_array",
                    max_episode_steps=max_steps,
                    render_on_demand=lazy,
                    **dict(env_kwargs or {}),
                )
                envs[spec.skill, mode, lazy] = (
                    TransformedEnv(env, InitTracker()),
                    _actor_for(env, policy, n_exec, assist),
                )
            tenv, (act, start) = envs[spec.skill, mode, lazy]
            results.append(
                _episode(tenv, act, start, spec, max_steps, video_dir, step_mdp, before_step)
            )
    finally:
        for tenv, _ in envs.values():
            tenv.close()
    return results


def _episode(
    tenv: Any,
    act: Callable,
    start: Callable,
    spec: EpisodeSpec,
    max_steps: int,
    video_dir: Any,
    step_mdp: Callable,
    before_step: BeforeStep | None = None,
) -> EpisodeResult:
    start(spec.seed)
    td = tenv.reset(seed=spec.seed)
    frames: dict[str, list[torch.Tensor]] = {}
    success, ret, steps = False, 0.0, 0
    tracker = CheckTracker()
    task_keys = getattr(tenv.base_env, "task_info_keys", None)  # None: every info entry
    with torch.no_grad():
        for t in range(1, max_steps + 1):
            steps = t
            if before_step is not None:
                before_step(spec, t - 1, tenv.base_env, td)
            td = act(td)
            td = tenv.step(td)
            nxt = td["next"]
            if spec.video:
                _grab_frames(tenv, nxt, frames)
            ret += float(nxt["reward"].sum())
            success = success or bool(nxt["success"].any())
            tracker.update(t, nxt, task_keys)
            if bool(nxt["done"].any()):
                break
            td = step_mdp(td)
    video = _save_video(frames, video_dir, spec) if spec.video and frames else None
    checks, values = tracker.to_dict()
    return EpisodeResult(
        spec.skill, spec.run, spec.seed, success, steps, ret, video, checks, values
    )


def _grab_frames(tenv: Any, nxt: Any, frames: dict[str, list[torch.Tensor]]) -> None:
    if tenv.base_env.obs_mode != "state":
        for cam in tenv.base_env.cameras:
            frames.setdefault(cam, []).append(nxt[keys.image_key(cam)][0])
    third = tenv.base_env.render()[0]  # (H, W, 3)
    frames.setdefault("third_person", []).append(third.permute(2, 0, 1).cpu())


def _save_video(frames: dict[str, list[torch.Tensor]], video_dir: Any, spec: EpisodeSpec) -> str:
    out = Path(video_dir or ".")
    out.mkdir(parents=True, exist_ok=True)
    h = frames[next(iter(frames))][0].shape[-2]
    stacked = {}
    for name, seq in frames.items():
        x = torch.stack(seq)
        if x.shape[-2] != h:  # the third-person camera may be larger: scale to the cameras' height
            x = (
                F.interpolate(
                    x.float(), size=(h, round(x.shape[-1] * h / x.shape[-2])), mode="area"
                )
                .round()
                .clamp(0, 255)
                .to(torch.uint8)
            )
        stacked[name] = x
    path = out / f"{spec.skill}_run{spec.run}_seed{spec.seed}.mp4"
    return str(save_video(side_by_side(stacked), path))


# -- parallel ---------------------------------------------------------------------------------
_WORKER_POLICY: dict[str, Any] = {}
#: This worker's handle on the inference server (empty: the worker loads its own copy).
_WORKER_SERVED: list[ServedPolicy] = []


def _worker_init(
    threads: int, served: list[ServedPolicy] | None = None, counter: Any = None
) -> None:
    torch.set_num_threads(threads)
    if served:  # each worker takes the next handle: its own response queue
        with counter.get_lock():
            i = counter.value
            counter.value += 1
        _WORKER_SERVED[:] = [served[i]]


def _worker_task(
    policy_spec: PolicySpec,
    episodes: list[EpisodeSpec],
    max_steps: int,
    video_dir: str | None,
    env_kwargs: dict[str, Any] | None = None,
) -> list[EpisodeResult]:
    key = repr(policy_spec)
    if _WORKER_SERVED:
        policy = _WORKER_SERVED[0]
    else:
        if key not in _WORKER_POLICY:
            _WORKER_POLICY.clear()
            _WORKER_POLICY[key] = _load_actor(policy_spec, "cpu")
        policy = _WORKER_POLICY[key]
    return run_episodes(
        episodes,
        policy,
        max_steps=max_steps,
        n_exec=policy_spec.n_exec,
        video_dir=video_dir,
        assist=policy_spec,
        env_kwargs=env_kwargs,
    )


def _chunks(episodes: Sequence[EpisodeSpec], workers: int) -> list[list[EpisodeSpec]]:
    """Group by skill (one env per skill per task), then split each skill across the workers."""
    by_skill: dict[str, list[EpisodeSpec]] = {}
    for e in episodes:
        by_skill.setdefault(e.skill, []).append(e)
    tasks = []
    for eps in by_skill.values():
        n = max(1, min(workers, len(eps)))
        tasks += [eps[i::n] for i in range(n)]
    return tasks


def run_episodes_parallel(
    episodes: Sequence[EpisodeSpec],
    policy_spec: PolicySpec,
    *,
    workers: int,
    max_steps: int = 200,
    video_dir: str | Path | None = None,
    on_result: Callable[[EpisodeResult], None] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    server: ServerOptions | None = None,
) -> list[EpisodeResult]:
    """Run ``episodes`` over ``workers`` processes; results come back in the input order.
    ``env_kwargs``: more :func:`mopa_rl.envs.make_env` arguments for every env.
    ``server``: serve one policy copy to all workers in batches (a checkpoint policy only;
    ``None``: each worker loads its own copy). The same noise either way: actions agree up to
    float rounding (bit for bit with ``max_batch_size=1``).

    Raises:
        RuntimeError: a worker died (the message names the skill and seeds it was running).
    """
    args = (episodes, policy_spec, workers, max_steps, video_dir, on_result, env_kwargs)
    if server is None or policy_spec.kind != "checkpoint":
        return _run_parallel(*args, served=None)
    policy = _load_actor(policy_spec, server.device or default_device())
    with serve_policy(policy, clients=max(1, workers), options=server) as service:
        return _run_parallel(*args, served=service.handles)


def _run_parallel(
    episodes: Sequence[EpisodeSpec],
    policy_spec: PolicySpec,
    workers: int,
    max_steps: int,
    video_dir: str | Path | None,
    on_result: Callable[[EpisodeResult], None] | None,
    env_kwargs: Mapping[str, Any] | None,
    served: list[ServedPolicy] | None,
) -> list[EpisodeResult]:
    if workers <= 1:
        policy = served[0] if served else _load_actor(policy_spec, "cpu")
        out = []
        for e in episodes:
            (r,) = run_episodes(
                [e],
                policy,
                max_steps=max_steps,
                n_exec=policy_spec.n_exec,
                video_dir=video_dir,
                assist=policy_spec,
                env_kwargs=env_kwargs,
            )
            out.append(r)
            if on_result is not None:
                on_result(r)
        return out
    threads = max(1, (os.cpu_count() or 1) // workers)
    results: dict[tuple[str, int, int], EpisodeResult] = {}
    ctx = mp.get_context("spawn")
    initargs = (threads, served, ctx.Value("i", 0)) if served else (threads,)
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_worker_init, initargs=initargs
    ) as pool:
        futures = {
            pool.submit(
                _worker_task,
                policy_spec,
                task,
                max_steps,
                None if video_dir is None else str(video_dir),
                dict(env_kwargs or {}),
            ): task
            for task in _chunks(episodes, workers)
        }
        for fut in as_completed(futures):
            task = futures[fut]
            try:
                done = fut.result()
            except BrokenProcessPool as err:
                seeds = [e.seed for e in task]
                raise RuntimeError(
                    f"an evaluation worker died while running {task[0].skill} seeds {seeds}: {err}"
                ) from err
            for r in done:
                results[(r.skill, r.run, r.seed)] = r
                if on_result is not None:
                    on_result(r)
    return [results[(e.skill, e.run, e.seed)] for e in episodes]
