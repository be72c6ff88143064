"""The paper's ablation table: train and evaluate the full model and each variant, same budget.

    python scripts/ablate.py data_dir=DEMOS out=OUT                       # tiny preset, CPU
    python scripts/ablate.py data_dir=DEMOS steps=300 eval_episodes=4 \\
        variants=[mopa,shared_query] out=OUT
    python scripts/ablate.py experiment=mopa_settable data_dir=DEMOS steps=null batch_size=null \\
        eval_runs=3 eval_episodes=100 eval_workers=8 \\
        'train_overrides=["model.backbone.pretrained_dir=/path/to/Qwen3-VL-2B-Instruct"]' out=OUT

For each variant (default: mopa, direct_vlm, shared_query, no_joint_attention,
no_corresponding_access, queries_4, queries_16; ``configs/model/variant/``) it runs
``scripts/train.py experiment=E data.dir=DEMOS train.steps=N ... +model/variant=<v>`` into
OUT/<v>/train, then ``scripts/evaluate.py`` into OUT/<v>/eval, each in its own process, with the
same demos, seeds (``seed`` for training and data sampling; evaluation seeds are the protocol's
held-out ones) and budget. Rerunning the command skips finished variants; a failed variant is
reported (OUT/<v>/status.json, train.log, eval.log) and the others go on; the exit status is 1 if
any failed. Writes OUT/results.{md,csv,json} (variant, average success, delta to the full model,
mean return and its delta) and OUT/ablation.png.

Time on CPU, tiny preset (measured 2026-12-14 on the 2-core machine while another job kept both
cores busy; ``steps=200 batch_size=32 eval_episodes=1 eval_workers=1``, SetTable quickstart
demos): training 48 s per variant (58 s for the first, which also converted the demos once),
evaluation 70-76 s (7 skills x 1 episode of up to 200 steps): about 2 minutes per variant, so
the 7 default variants take about 15 minutes, and about twice the evaluation time with the
defaults' 2 episodes per skill. Training time grows linearly with ``steps`` (the quickstart's 1500
steps: about 4.3 min), evaluation with runs x episodes / workers. The same command runs the
paper's setting with experiment=mopa_settable (Qwen3-VL-2B, batch 64, 100k AdamW steps; keep the
preset's budget with steps=null batch_size=null and pass the backbone directory through
train_overrides): scripts/train.py then trains on the GPU (one process per variant, no torchrun),
and scripts/evaluate.py evaluates as it always does (its workers load the policy on the CPU).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from mopa_rl.analysis.ablation import (
    AblationSettings,
    available_variants,
    check_variants,
    run_variant,
)
from mopa_rl.analysis.ablation_table import write_ablation_report
from mopa_rl.models.variants import ablation_configs

SCRIPTS = Path(__file__).resolve().parent
CONFIGS = SCRIPTS.parent / "configs"
DEFAULT_VARIANTS = list(ablation_configs())  # registered variants, then the bank-size sweep


@dataclass
class AblateConfig:
    data_dir: str = MISSING
    """Folder of .h5 demo files shared by every variant (scripts/make_demos.py output)."""
    suite: str = "MiniHAB-SetTable"
    """Suite trained on and evaluated (or one env id)."""
    experiment: str = "quickstart"
    """Training preset (configs/experiment/): quickstart (tiny, CPU) | mopa_settable."""
    variants: list[str] = field(default_factory=lambda: list(DEFAULT_VARIANTS))
    """Variants to run (configs/model/variant/); mopa is the reference row."""
    reference: str = "mopa"
    """Variant the deltas are taken against."""
    steps: int | None = 200
    """Training steps per variant (null: the experiment's)."""
    batch_size: int | None = 32
    """Training batch size (null: the experiment's)."""
    seed: int = 0
    """Training and data-sampling seed of every variant."""
    eval_runs: int = 1
    eval_episodes: int = 2
    """Held-out episodes per skill and run."""
    eval_workers: int = 2
    eval_max_steps: int = 200
    cache_dir: str | None = None
    """Converted-demo cache (null: the training default)."""
    train_overrides: list[str] = field(default_factory=list)
    """Extra scripts/train.py overrides, the same for every variant."""
    eval_overrides: list[str] = field(default_factory=list)
    """Extra scripts/evaluate.py overrides."""
    out: str = MISSING


ConfigStore.instance().store(name="ablate_schema", node=AblateConfig)


def _settings(cfg: AblateConfig) -> AblationSettings:
    known = available_variants(CONFIGS)
    check_variants(cfg.variants, known)
    if cfg.reference not in known:
        raise ValueError(f"reference={cfg.reference!r} is not a variant; known: {known}")
    if not Path(cfg.data_dir).is_dir():
        raise FileNotFoundError(f"data_dir={cfg.data_dir!r} is not a directory")
    for name in ("steps", "batch_size", "eval_runs", "eval_episodes", "eval_workers"):
        value = getattr(cfg, name)
        if value is not None and value < 1:
            raise ValueError(f"{name}={value} must be >= 1")
    return AblationSettings(
        suite=cfg.suite,
        data_dir=str(Path(cfg.data_dir).resolve()),
        experiment=cfg.experiment,
        steps=cfg.steps,
        batch_size=cfg.batch_size,
        seed=cfg.seed,
        eval_runs=cfg.eval_runs,
        eval_episodes=cfg.eval_episodes,
        eval_max_steps=cfg.eval_max_steps,
        cache_dir=cfg.cache_dir,
        train_overrides=tuple(cfg.train_overrides),
        eval_overrides=tuple(cfg.eval_overrides),
    )


@hydra.main(version_base="1.3", config_path="../configs", config_name="ablate")
def main(dcfg: Any) -> None:
    cfg: AblateConfig = OmegaConf.to_object(dcfg)
    settings = _settings(cfg)
    out = Path(cfg.out).resolve()
    outcomes = []
    for i, variant in enumerate(cfg.variants, 1):
        print(f"[ablate] {i}/{len(cfg.variants)} {variant} -> {out / variant}", flush=True)
        o = run_variant(settings, variant, out, SCRIPTS, cfg.eval_workers)
        times = ", ".join(f"{k} {v:.0f} s" for k, v in o.times.items())
        state = "already done, skipped" if o.status == "skipped" else o.status
        print(f"[ablate] {variant}: {state}" + (f" ({times})" if times else ""), flush=True)
        if o.error:
            print(f"[ablate] {variant}: {o.error}", flush=True)
        outcomes.append(o)
    paths, table = write_ablation_report(out, outcomes, settings.to_dict(), cfg.reference)
    print("\n" + table + "\n")
    print(f"[ablate] wrote {', '.join(str(p) for p in paths.values())}")
    failed = [o.variant for o in outcomes if o.status == "failed"]
    if failed:
        raise SystemExit(f"[ablate] failed variant(s): {failed}; see OUT/<variant>/status.json")


if __name__ == "__main__":
    main()
