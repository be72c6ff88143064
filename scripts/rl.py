"""RL fine-tuning (PPO on ReinFlow-style noisy flow chains) from an imitation checkpoint.

    python scripts/rl.py checkpoint=RUN_DIR suite=MiniHAB-Drawer out=RL_DIR
    python scripts/rl.py checkpoint=RUN_DIR suite=MiniHAB-SetTable iterations=100 \\
        decisions_per_iteration=1024 reward=sparse kl_coeff=0.01 workers=2 out=RL_DIR
    python scripts/rl.py ... out=RL_DIR        # again: resumes after the last finished iteration
    python scripts/evaluate.py checkpoint=RL_DIR/best split=test out=EVAL_DIR

Each iteration collects decisions (one per replanning step: the chunk's first n_exec actions,
rewards discounted per env step) in TorchRL collector workers, computes GAE and runs
ClipPPOLoss epochs on the chains' exact log-densities. Every eval_every iterations the policy is
saved (RL_DIR/iter_<k>/policy) and evaluated on the validation seeds; the best is RL_DIR/best.
Writes RL_DIR/summary.json, RL_DIR/state.json, RL_DIR/curve.png (success vs environment steps).
"""

from __future__ import annotations

from typing import Any

import hydra
from hydra.core.config_store import ConfigStore

from mopa_rl.online.report import summary_table
from mopa_rl.rl.config import RLConfig
from mopa_rl.rl.run import run_rl

ConfigStore.instance().store(name="rl_schema", node=RLConfig)


@hydra.main(version_base="1.3", config_path="../configs", config_name="rl")
def main(cfg: Any) -> None:
    summary = run_rl(cfg)
    print(summary_table(summary))
    best = summary["best"]
    sec = summary["seconds"]
    print(
        f"[rl] {summary['env_steps']} env steps; seconds: collect {sec['collect']:.0f}, "
        f"update {sec['update']:.0f}, eval {sec['eval']:.0f}"
    )
    print(f"[rl] best: iteration {best['iteration']} ({best['mean']:.1f}%), {best['link']}")
    print(f"[rl] summary: {cfg.out}/summary.json; curve: {cfg.out}/curve.png")


if __name__ == "__main__":
    main()
