"""DAgger (or success-filtered self-imitation) from an imitation checkpoint, on MiniHAB.

    python scripts/dagger.py checkpoint=RUN_DIR suite=MiniHAB-SetTable iterations=K out=DAGGER_DIR
    python scripts/dagger.py checkpoint=RUN_DIR suite=MiniHAB-PickApple-v0 iterations=4 \\
        episodes_per_skill=8 train_steps=500 workers_per_skill=2 beta0=1.0 beta_decay=0.5 out=DIR
    python scripts/dagger.py checkpoint=RUN_DIR labels=self iterations=3 out=DIR   # self-imitation
    python scripts/dagger.py checkpoint=RUN_DIR iterations=10 patience=3 workers=2 out=DIR
    python scripts/dagger.py ... out=DAGGER_DIR        # again: resumes after the last finished iteration
    python scripts/evaluate.py checkpoint=DAGGER_DIR/best out=EVAL_DIR   # the best iteration

Each iteration rolls out the mixture policy (the demonstrator with probability beta_k) in TorchRL
collector workers (``workers``, default one per CPU core, each cycling through its share of the skills),
appends the visited states with the demonstrator's labels to the memory-mapped buffer, trains
``train_steps`` steps and evaluates on the same held-out seeds. The best iteration (suite mean
success, ties by mean return) is kept as DAGGER_DIR/best; ``patience=P`` stops after P iterations
without a new best. Writes DAGGER_DIR/iter_<k>/ (results.json like scripts/evaluate.py,
rollouts/), DAGGER_DIR/summary.json (success per iteration, the best one), DAGGER_DIR/best,
DAGGER_DIR/success_curve.png and DAGGER_DIR/train/ (checkpoints, logs).
"""

from __future__ import annotations

from typing import Any

import hydra
from hydra.core.config_store import ConfigStore

from mopa_rl.online.dagger import DaggerConfig, run_dagger
from mopa_rl.online.report import plot_curve, summary_table
from mopa_rl.train.config import register_train_configs

register_train_configs()
ConfigStore.instance().store(name="dagger_schema", node=DaggerConfig)


@hydra.main(version_base="1.3", config_path="../configs", config_name="dagger")
def main(cfg: Any) -> None:
    summary = run_dagger(cfg)
    png = plot_curve(summary, f"{cfg.out}/success_curve.png")
    print(summary_table(summary))
    best = summary["best"]
    stop = " (stopped early)" if summary["stopped_early"] else ""
    print(
        f"[dagger] best: iteration {best['iteration']}{stop}, {best['link']} -> {best['checkpoint']}"
    )
    print(f"[dagger] summary: {cfg.out}/summary.json; curve: {png}")


if __name__ == "__main__":
    main()
