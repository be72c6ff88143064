"""Imitation training of a MoPA policy on demonstrations (one policy per suite).

    python scripts/train.py experiment=quickstart data.dir=DIR train.steps=N out=RUN_DIR
    python scripts/train.py experiment=quickstart data.dir=DIR out=RUN_DIR resume=true
    python scripts/train.py experiment=mopa_settable data.dir=DIR \\
        model.backbone.pretrained_dir=/path/to/Qwen3-VL-2B-Instruct out=RUN_DIR
    torchrun --nproc_per_node=8 scripts/train.py experiment=mopa_settable ...   # DDP (FSDP: train.distributed=fsdp)
    python scripts/train.py experiment=minihab_cpu data.dir=DIR 'seeds=[0,1,2]' jobs=2 out=ROOT   # a seed set

Writes RUN_DIR/checkpoints/{step_N,last}/ (policy + optimizer/scheduler/sampler/RNG state),
RUN_DIR/logs/ (TorchRL logger: csv by default) and RUN_DIR/config.json. With ``seeds=[...]``:
one such run per training seed in ROOT/seed_<k>/ (``jobs`` side by side, each its own process
and ``cores // jobs`` threads, output in ROOT/seed_<k>/train.log) and ROOT/seeds.json
(:mod:`mopa_rl.train.seeds`); ``scripts/evaluate.py checkpoint=ROOT`` evaluates every seed.
"""

from __future__ import annotations

from typing import Any

import hydra

from mopa_rl.train.config import register_train_configs
from mopa_rl.train.loop import train
from mopa_rl.train.seeds import train_seeds

register_train_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="train")
def main(cfg: Any) -> None:
    if cfg.seeds:
        runs = train_seeds(cfg)
        print(f"[train] seed set {cfg.out}: seeds {[r.seed for r in runs]} finished")
        return
    if cfg.jobs != 1:
        raise ValueError(f"jobs={cfg.jobs} runs seeds side by side: give seeds=[...] too")
    result = train(cfg)
    print(
        f"[train] {result.steps} steps, final loss {result.final_loss:.4f}, "
        f"{result.samples_per_s:.1f} samples/s, data wait {100 * result.data_wait_share:.1f}% of the time; "
        f"checkpoint {result.last_checkpoint}"
    )


if __name__ == "__main__":
    main()
