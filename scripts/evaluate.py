"""Evaluate a checkpoint (or the privileged demonstrators) with the paper's protocol.

    python scripts/evaluate.py checkpoint=RUN_DIR suite=MiniHAB-SetTable runs=3 episodes=100 out=EVAL_DIR
    python scripts/evaluate.py policy=demonstrator suite=MiniHAB-SetTable runs=1 episodes=20 out=EVAL_DIR
    python scripts/evaluate.py checkpoint=RUN_DIR with_demonstrator=true videos=2 workers=2 out=EVAL_DIR
    python scripts/evaluate.py checkpoint=RUN_DIR inference=server workers=8 out=EVAL_DIR
    python scripts/evaluate.py 'checkpoints={MiniHAB-Pick:RUN_A,MiniHAB-Place:RUN_B,MiniHAB-Drawer:RUN_C,MiniHAB-OpenFridge-v0:RUN_D}' out=EVAL_DIR
    python scripts/evaluate.py checkpoint=SEED_SET split=test runs=3 episodes=100 out=EVAL_DIR   # a reported row

For each skill: ``runs`` runs of ``episodes`` held-out episodes of ``split`` (``val``, the default:
choosing recipes, iterations and checkpoints; ``test``: reported rows only; seeds from
mopa_rl.splits, disjoint from the demo seeds), at most ``max_steps`` steps, chunk execution (2 of
4 actions, then replan). Writes EVAL_DIR/results.{json,csv,md}, success.png, episodes.jsonl and
videos/ (head | hand | third-person camera), and prints the table. A seed set
(``train.py 'seeds=[...]'``; also as the values of ``checkpoints=``) is evaluated seed by seed on
the same episodes into EVAL_DIR/seed_<k>/, and EVAL_DIR's report is the mean and spread over
seeds with the per-seed rows (mopa_rl.eval.seeds).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf
from tqdm.auto import tqdm

from mopa_rl.checkpoints import CHECKPOINTS, POLICY_CONFIG, resolve, seed_runs
from mopa_rl.deprecation import rename_field, renamed
from mopa_rl.eval.protocol import evaluate_suite, route_skills, suite_protocol, suite_skills
from mopa_rl.eval.report import TABLE_LEGEND, markdown_table, read_episodes, write_report
from mopa_rl.eval.runner import PolicySpec
from mopa_rl.eval.seeds import evaluate_seed_set, seed_set_entry
from mopa_rl.models.checkpoint import read_policy_config
from mopa_rl.serving import ServerOptions
from mopa_rl.splits import check_eval_split


@dataclass
class EvaluateConfig:
    checkpoint: str | None = None
    """A run directory (its checkpoints/last is used) or a checkpoint directory."""
    checkpoints: Any = None
    """One checkpoint per skill group instead of ``checkpoint``: {suite or skill env id: run or
    checkpoint directory} (typed Any: Hydra's struct mode refuses new keys in a typed dict). Each skill of ``suite`` is run by the checkpoint whose key covers it
    (exactly one must), on the same seeds, and the report has one row for the suite."""
    policy: str = "checkpoint"
    """checkpoint | demonstrator."""
    suite: str = "MiniHAB-SetTable"
    split: str = "val"
    """val: the validation seeds (every recipe, iteration and checkpoint choice) | test: the test
    seeds, for the rows a results table reports (touch them once per recipe)."""
    runs: int = 3
    episodes: int = 100
    workers: int = 2
    """Worker processes (one CPU simulation each)."""
    max_steps: int = 200
    videos: int = 0
    """Episodes filmed per skill (first run)."""
    ema: bool = True
    """Use the EMA weights when the checkpoint has them."""
    noise_scale: float = 1.0
    """Scale of the flow's starting noise (1: sample the policy; 0: its deterministic mean flow)."""
    n_exec: int | None = None
    """Actions executed per chunk (null: the policy's, 2 of 4)."""
    with_demonstrator: bool = False
    """Also evaluate the privileged demonstrators on the same seeds (upper reference row)."""
    demonstrator_dims: list[int] = field(default_factory=list)
    """Diagnostic hybrid: the demonstrator supplies these whole-body action dims every step (Fetch:
    0-6 arm, 7 gripper, 8 torso, 9-10 base), the checkpoint the rest."""
    demonstrator_prob: float = 0.0
    """Diagnostic hybrid: the demonstrator's whole action on this share of steps, at random."""
    robot_mesh_keep: float | None = None
    """Render the robot from visual meshes decimated to this share of their triangles (0.25:
    about 2x faster cameras on a CPU, images slightly different; docs/results.md). null: the
    original meshes. Recorded in results.json's protocol."""
    inference: str = "local"
    """local: each worker process loads its own policy copy; server: one copy in this process (on
    the GPU where there is one) serves every worker in batches (TorchRL's inference server,
    mopa_rl.serving). The same noise either way: actions agree up to float rounding."""
    inference_device: str | None = None
    """inference=server: the policy's device (null: cuda when available, else cpu)."""
    inference_max_batch: int | None = None
    """inference=server: most requests per forward pass (null: the number of workers)."""
    out: str = MISSING
    # Deprecated spellings of the three keys above (the demonstrators were called experts): still
    # accepted, with a warning naming the new key; so is policy=expert.
    with_expert: bool | None = None
    expert_dims: list[int] | None = None
    expert_prob: float | None = None


ConfigStore.instance().store(name="evaluate_schema", node=EvaluateConfig)


def _run(
    cfg: EvaluateConfig, spec: PolicySpec | dict[str, PolicySpec], out: Path, name: str
) -> Any:
    total = len(suite_skills(cfg.suite)) * cfg.runs * cfg.episodes
    with tqdm(total=total, desc=f"eval {name}", unit="ep", dynamic_ncols=True) as bar:

        def tick(r: Any) -> None:
            bar.update(1)
            bar.set_postfix(skill=r.skill.split("-")[1] if "-" in r.skill else r.skill)

        return evaluate_suite(
            spec,
            cfg.suite,
            runs=cfg.runs,
            episodes=cfg.episodes,
            workers=cfg.workers,
            max_steps=cfg.max_steps,
            videos=cfg.videos,
            out_dir=out,
            name=name,
            on_result=tick,
            env_kwargs=_env_kwargs(cfg),
            server=_server_options(cfg),
            split=cfg.split,
        )


def _env_kwargs(cfg: EvaluateConfig) -> dict[str, Any] | None:
    return {"robot_mesh_keep": cfg.robot_mesh_keep} if cfg.robot_mesh_keep is not None else None


@hydra.main(version_base="1.3", config_path="../configs", config_name="evaluate")
def main(dcfg: Any) -> None:
    cfg: EvaluateConfig = resolve_deprecated(OmegaConf.to_object(dcfg))
    if cfg.policy not in ("checkpoint", "demonstrator"):
        raise ValueError(f"policy must be 'checkpoint' or 'demonstrator', got {cfg.policy!r}")
    check_eval_split(cfg.split)
    _server_options(cfg)  # a bad inference= fails before any episode runs
    out = Path(cfg.out)
    reports: list[Any] = []
    primary: PolicySpec | dict[str, PolicySpec] | None = None
    extra: dict[str, Any] = {}
    if cfg.policy == "checkpoint":
        policies, label = _policies(cfg)
        primary = next(iter(policies.values()))
        protocol = {"protocol": _protocol(cfg, primary)}
        if None in policies:  # one policy
            reports.append(_run(cfg, primary, out, label)[0])
        else:  # a seed set: every seed on the same episodes, then mean and spread over seeds
            aggregate, per_seed, _ = evaluate_seed_set(
                policies, lambda pol, sub, nm: _run(cfg, pol, sub, nm), out_dir=out, name=label,
                extra=protocol,
            )  # fmt: skip
            reports += [aggregate, *per_seed.values()]
            extra["seed_set"] = seed_set_entry(per_seed)
    elif cfg.demonstrator_dims or cfg.demonstrator_prob or cfg.checkpoints:
        raise ValueError(
            "demonstrator_dims / demonstrator_prob make a checkpoint a hybrid and checkpoints= "
            "names checkpoints: use policy=checkpoint"
        )
    if cfg.policy == "demonstrator" or cfg.with_demonstrator:
        sub = out if primary is None else out / "demonstrator"
        reports.append(_run(cfg, PolicySpec("demonstrator"), sub, "demonstrator")[0])
    if primary is not None and cfg.with_demonstrator:
        # One table with a row per policy; the first is the primary result at the top level, and
        # the top-level episodes.jsonl is the primary's alone (demonstrator/episodes.jsonl the
        # demonstrator's), so scripts/compare.py can pair either with another evaluation.
        body = {"protocol": _protocol(cfg, primary), **extra}
        write_report(out, reports, read_episodes(out / "episodes.jsonl"), body)
    table = markdown_table(reports)
    print("\n" + table + "\n\n" + TABLE_LEGEND + "\n")
    print(
        f"[evaluate] {cfg.split} split; wrote {out / 'results.json'}, {out / 'results.md'}, "
        f"{out / 'success.png'}" + (f", videos in {out / 'videos'}" if cfg.videos else "")
    )


def _protocol(cfg: EvaluateConfig, policy: PolicySpec | dict[str, PolicySpec]) -> dict[str, Any]:
    return suite_protocol(
        policy,
        runs=cfg.runs,
        episodes=cfg.episodes,
        max_steps=cfg.max_steps,
        env_kwargs=_env_kwargs(cfg),
        server=_server_options(cfg),
        split=cfg.split,
    )


def _policies(
    cfg: EvaluateConfig,
) -> tuple[dict[int | None, PolicySpec | dict[str, PolicySpec]], str]:
    """``{None: policy}`` for one checkpoint (or one per skill group), ``{training seed:
    policy}`` for seed sets, and the row label. With ``checkpoints=``, either every value is a
    seed set with the same seeds (seed k of each group acts together) or none is."""
    _check_routes(cfg)
    paths = dict(cfg.checkpoints) if cfg.checkpoints else {"": cfg.checkpoint}
    sets = {
        key: seed_runs(p) if p is not None and Path(p).is_dir() else None
        for key, p in paths.items()
    }
    if all(v is None for v in sets.values()):
        policy, label = _checkpoint_policy(cfg, paths)
        return {None: policy}, label
    if any(v is None for v in sets.values()):
        raise ValueError(
            f"checkpoints= mixes seed sets and single runs ({paths}): give every group a seed set "
            "with the same seeds, or every group one run"
        )
    seeds = {key: sorted(v) for key, v in sets.items() if v is not None}
    first = next(iter(seeds.values()))
    if any(s != first for s in seeds.values()):
        raise ValueError(f"the seed sets of checkpoints= have different seeds: {seeds}")
    names = {key: Path(p).name for key, p in paths.items()}
    out: dict[int | None, Any] = {}
    label = ""
    for k in first:
        per_seed = {key: str(runs[k]) for key, runs in sets.items() if runs is not None}
        out[k], label = _checkpoint_policy(cfg, per_seed, names)
    return out, label


def _check_routes(cfg: EvaluateConfig) -> None:
    if cfg.checkpoint is not None and cfg.checkpoints:
        raise ValueError("give checkpoint=RUN or checkpoints={suite or skill: RUN, ...}, not both")
    if cfg.checkpoints is not None and not (
        isinstance(cfg.checkpoints, dict)
        and all(isinstance(k, str) and isinstance(v, str) for k, v in cfg.checkpoints.items())
    ):
        raise ValueError(
            f"checkpoints= must map suite or skill names to run directories, e.g. "
            f"'checkpoints={{MiniHAB-Pick:runs/pick,MiniHAB-Place:runs/place}}'; got {cfg.checkpoints!r}"
        )


def _checkpoint_policy(
    cfg: EvaluateConfig, paths: dict[str, str | None], names: dict[str, str] | None = None
) -> tuple[PolicySpec | dict[str, PolicySpec], str]:
    """``{"": path}`` -> one spec and its row label; ``{key: path}`` (``checkpoints=``) ->
    ``{key: spec}`` (the keys checked against ``suite`` before any episode runs) and a label
    naming every run (``names``: the labels' run names, by key; default: from the paths)."""
    specs: dict[str, PolicySpec] = {}
    labels, models = [], []
    for key, path in paths.items():
        ckpt = resolve(path)  # a run, checkpoint, last, best or policy folder
        labels.append(
            names[key]
            if names
            else ckpt.parent.parent.name
            if ckpt.parent.name == CHECKPOINTS
            else ckpt.name
        )
        models.append(_model_label(ckpt))
        specs[key] = PolicySpec(
            "checkpoint",
            str(ckpt),
            cfg.ema,
            cfg.n_exec,
            _check_assist(cfg, ckpt),
            cfg.demonstrator_prob,
            cfg.noise_scale,
        )
    if cfg.checkpoints:
        route_skills(specs, suite_skills(cfg.suite))  # a key that covers nothing fails now
        label = f"{' / '.join(dict.fromkeys(models))} per skill group ({' + '.join(labels)})"
        policy: PolicySpec | dict[str, PolicySpec] = specs
    else:
        label = f"{models[0]} ({labels[0]})"
        policy = specs[""]
    first = next(iter(specs.values()))
    if cfg.n_exec is not None:
        label += f", exec {cfg.n_exec}"
    if cfg.noise_scale != 1.0:
        label += f", noise x{cfg.noise_scale:g}"
    if first.assisted:
        label += (
            f" + demonstrator dims {list(first.demonstrator_dims)} / p={cfg.demonstrator_prob:g}"
        )
    return policy, label


def _server_options(cfg: EvaluateConfig) -> ServerOptions | None:
    """``inference=server`` -> how the server batches; ``local`` -> None (per-worker copies)."""
    if cfg.inference not in ("local", "server"):
        raise ValueError(f"inference must be 'local' or 'server', got {cfg.inference!r}")
    if cfg.inference == "local":
        return None
    return ServerOptions(max_batch_size=cfg.inference_max_batch, device=cfg.inference_device)


def resolve_deprecated(cfg: EvaluateConfig) -> EvaluateConfig:
    """Move the deprecated ``expert`` spellings to their ``demonstrator`` keys (with a warning)."""
    for old in ("with_expert", "expert_dims", "expert_prob"):
        rename_field(cfg, old, old.replace("expert", "demonstrator"))
    if cfg.policy == "expert":
        renamed("policy=expert", "policy=demonstrator", stacklevel=2)
        cfg.policy = "demonstrator"
    return cfg


def _model_label(ckpt: Path) -> str:
    """``MoPA`` or ``state-MLP``, from the checkpoint's config (older ones are MoPA's)."""
    arch = read_policy_config(ckpt)[0].architecture
    return {"state_mlp": "state-MLP"}.get(arch, "MoPA")


def _check_assist(cfg: EvaluateConfig, ckpt: Path) -> tuple[int, ...]:
    """``demonstrator_dims`` as a tuple, checked against the checkpoint's action size."""
    if not 0.0 <= cfg.demonstrator_prob <= 1.0:
        raise ValueError(f"demonstrator_prob must be in [0, 1], got {cfg.demonstrator_prob}")
    if not cfg.demonstrator_dims:
        return ()
    size = read_policy_config(ckpt)[1].action_dim
    bad = [d for d in cfg.demonstrator_dims if d < 0 or (size is not None and d >= size)]
    if bad or len(set(cfg.demonstrator_dims)) != len(cfg.demonstrator_dims):
        raise ValueError(
            f"demonstrator_dims={list(cfg.demonstrator_dims)}: need distinct indices in 0..{(size or 1) - 1} "
            f"of the whole-body action ({ckpt / POLICY_CONFIG})"
        )
    return tuple(cfg.demonstrator_dims)


if __name__ == "__main__":
    main()
