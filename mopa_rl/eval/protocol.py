"""The paper's evaluation protocol over a suite: R runs x E held-out episodes per skill.

``evaluate_suite`` runs a checkpoint (or the privileged demonstrators) in worker processes and
writes the report; ``evaluate_module`` evaluates a policy object in this process (periodic
evaluation during training). Seeds come from :func:`mopa_rl.splits.eval_seeds` of one split
(``"val"``, the default, to choose recipes, iterations and checkpoints; ``"test"`` for reported
rows), are recorded per episode in ``episodes.jsonl``, and the split in the report's protocol.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from mopa_rl.serving import ServerOptions
from mopa_rl.splits import check_eval_split, eval_seeds

from .report import EpisodeResult, SuiteReport, summarize, write_report
from .runner import EpisodeSpec, PolicySpec, run_episodes, run_episodes_parallel

__all__ = [
    "episode_plan",
    "evaluate_module",
    "evaluate_suite",
    "policy_settings",
    "route_skills",
    "suite_protocol",
    "suite_skills",
]


def suite_skills(suite: str | Sequence[str]) -> list[str]:
    """A suite name (``"MiniHAB-SetTable"``), one skill's env id, or a list of env ids -> env ids."""
    if not isinstance(suite, str):
        return list(suite)
    from mopa_rl.envs.minihab import SKILLS
    from mopa_rl.envs.minihab import suite_skills as minihab_suite

    return [suite] if suite in SKILLS else list(minihab_suite(suite))


def episode_plan(
    skills: Sequence[str], runs: int, episodes: int, videos: int = 0, split: str = "val"
) -> list[EpisodeSpec]:
    """Every (skill, run, seed) of ``split``; the first ``videos`` episodes of each skill's first
    run are filmed."""
    if runs < 1 or episodes < 1:
        raise ValueError(f"runs and episodes must be >= 1, got runs={runs}, episodes={episodes}")
    return [
        EpisodeSpec(skill, run, seed, video=run == 0 and i < videos)
        for skill in skills
        for run in range(runs)
        for i, seed in enumerate(eval_seeds(run, episodes, split))
    ]


def route_skills(routes: Mapping[str, Any], skills: Sequence[str]) -> dict[str, str]:
    """Which key of ``routes`` covers each skill: ``{skill: key}`` in ``skills``' order.

    A key is a suite name (``"MiniHAB-Pick"``) or one skill's env id; every skill must be covered
    by exactly one key, and every key must cover a skill of ``skills`` (a typo fails here, not as
    a silently missing row).

    Raises:
        ValueError: a skill covered by no key or by two, or a key that covers none of ``skills``.
    """
    if not routes:
        raise ValueError("no routes given: need at least one {suite or skill: checkpoint}")
    owner: dict[str, str] = {}
    for key in routes:
        try:
            covered = [key] if key in skills else suite_skills(key)
        except KeyError:
            raise ValueError(f"route key {key!r} is neither a MiniHAB suite nor a skill") from None
        mine = [s for s in skills if s in covered]
        if not mine:
            raise ValueError(
                f"route key {key!r} covers none of the evaluated skills {list(skills)}"
            )
        for skill in mine:
            if skill in owner:
                raise ValueError(
                    f"skill {skill} is covered by two route keys: {owner[skill]!r} and {key!r}"
                )
            owner[skill] = key
    missing = [s for s in skills if s not in owner]
    if missing:
        raise ValueError(f"no route covers {missing}; route keys: {list(routes)}")
    return {s: owner[s] for s in skills}


def policy_settings(policy: PolicySpec | Mapping[str, PolicySpec]) -> dict[str, Any]:
    """How ``policy`` acts, for the report's protocol: a checkpoint's path, EMA weights or not,
    the actions executed per chunk (the checkpoint's own ``n_exec`` when the spec leaves it
    unset), the flow's noise scale and any demonstrator hybrid. Two evaluations that differ only
    here (e.g. ``n_exec=1`` against the default 2 of 4, worth 30 points on Place,
    docs/results.md) are told apart by ``results.json`` alone. A mapping of policies per skill
    group gives ``{"kind": "routed", "routes": {key: settings}}``."""
    if not isinstance(policy, PolicySpec):
        return {"kind": "routed", "routes": {k: policy_settings(v) for k, v in policy.items()}}
    if policy.kind != "checkpoint":
        return {"kind": policy.kind}
    n_exec = policy.n_exec
    if n_exec is None and policy.path is not None:
        from mopa_rl.checkpoints import resolve
        from mopa_rl.models.checkpoint import read_policy_config

        try:
            n_exec = read_policy_config(resolve(policy.path))[0].n_exec
        except (FileNotFoundError, ValueError):  # unreadable here: the workers fail loudly
            n_exec = None
    out: dict[str, Any] = {
        "kind": "checkpoint",
        "checkpoint": policy.path,
        "ema": policy.ema,
        "n_exec": n_exec,
        "noise_scale": policy.noise_scale,
    }
    if policy.assisted:
        out["demonstrator_dims"] = list(policy.demonstrator_dims)
        out["demonstrator_prob"] = policy.demonstrator_prob
    return out


def evaluate_suite(
    policy: PolicySpec | Mapping[str, PolicySpec],
    suite: str | Sequence[str],
    *,
    runs: int = 3,
    episodes: int = 100,
    workers: int = 1,
    max_steps: int = 200,
    videos: int = 0,
    out_dir: str | Path,
    name: str | None = None,
    on_result: Callable[[EpisodeResult], None] | None = None,
    extra: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    server: ServerOptions | None = None,
    split: str = "val",
) -> tuple[SuiteReport, dict[str, Path]]:
    """Evaluate ``policy`` on every skill of ``suite`` and write the report into ``out_dir``
    (``env_kwargs``: more :func:`mopa_rl.envs.make_env` arguments, recorded in the protocol;
    ``server``: one batched policy copy for all workers, see :func:`run_episodes_parallel`;
    ``split``: ``"val"`` to choose with, ``"test"`` for a reported row).

    ``policy`` may be a mapping ``{suite or skill: PolicySpec}`` (one policy per skill group,
    :func:`route_skills`): each skill is run by its group's policy on the same seeds, and the
    report is one row over the whole suite, as if one policy had acted; the protocol records
    each group's settings under its key."""
    skills = suite_skills(suite)
    plan = episode_plan(skills, runs, episodes, videos, split)
    out = Path(out_dir)
    common = dict(
        workers=workers,
        max_steps=max_steps,
        video_dir=out / "videos",
        on_result=on_result,
        env_kwargs=env_kwargs,
        server=server,
    )
    if isinstance(policy, PolicySpec):
        results = run_episodes_parallel(plan, policy, **common)
    else:
        owner = route_skills(policy, skills)
        by_episode: dict[tuple[str, int, int], EpisodeResult] = {}
        for key, spec in policy.items():  # one group at a time: each its own worker processes
            group = [e for e in plan if owner[e.skill] == key]
            for r in run_episodes_parallel(group, spec, **common):
                by_episode[(r.skill, r.run, r.seed)] = r
        results = [by_episode[(e.skill, e.run, e.seed)] for e in plan]  # the plan's order
    label = name or _default_label(policy)
    report = summarize(label, results, skills)
    protocol = suite_protocol(
        policy,
        runs=runs,
        episodes=episodes,
        max_steps=max_steps,
        env_kwargs=env_kwargs,
        server=server,
        split=split,
    )
    paths = write_report(out, [report], results, {"protocol": protocol, **dict(extra or {})})
    return report, paths


def suite_protocol(
    policy: PolicySpec | Mapping[str, PolicySpec],
    *,
    runs: int,
    episodes: int,
    max_steps: int,
    env_kwargs: Mapping[str, Any] | None = None,
    server: ServerOptions | None = None,
    split: str = "val",
) -> dict[str, Any]:
    """What a report of :func:`evaluate_suite` records as its ``"protocol"``: the episode plan,
    the split and its seeds, the policy's settings, the env options and (when a checkpoint was
    served) the inference server's."""
    specs = [policy] if isinstance(policy, PolicySpec) else list(policy.values())
    served = any(spec.kind == "checkpoint" for spec in specs)
    return {
        "runs": runs,
        "episodes": episodes,
        "max_steps": max_steps,
        "split": check_eval_split(split),
        "seeds": f"mopa_rl.splits.eval_seeds(run, {episodes}, {split!r})",
        "policy": policy_settings(policy),
        **({"env_kwargs": dict(env_kwargs)} if env_kwargs else {}),
        **({"inference_server": asdict(server)} if server and served else {}),
    }


def _default_label(policy: PolicySpec | Mapping[str, PolicySpec]) -> str:
    if not isinstance(policy, PolicySpec):
        return " + ".join(_default_label(spec) for spec in policy.values())
    return "demonstrator" if policy.kind == "demonstrator" else Path(policy.path or "policy").name


def evaluate_module(
    policy: Any,
    *,
    suite: str | Sequence[str],
    runs: int = 1,
    episodes: int = 5,
    max_steps: int = 200,
    out_dir: str | Path,
    name: str = "policy",
    split: str = "val",
) -> SuiteReport:
    """Evaluate a policy object in this process (no worker processes, no checkpoint needed;
    training's periodic evaluation, on the validation split)."""
    skills = suite_skills(suite)
    plan = episode_plan(skills, runs, episodes, split=split)
    results = run_episodes(plan, policy, max_steps=max_steps)
    report = summarize(name, results, skills)
    write_report(
        out_dir,
        [report],
        results,
        {
            "protocol": {
                "runs": runs,
                "episodes": episodes,
                "max_steps": max_steps,
                "split": check_eval_split(split),
            }
        },
    )
    return report
