"""Imitation training of a MoPA policy on demonstrations (one policy per suite).

    python scripts/train.py experiment=quickstart data.dir=DIR train.steps=N out=RUN_DIR
    python scripts/train.py experiment=quickstart data.dir=DIR out=RUN_DIR resume=true
    python scripts/train.py experiment=mopa_settable data.dir=DIR \\
        model.backbone.pretrained_dir=/path/to/Qwen3-VL-2B-Instruct out=RUN_DIR
    torchrun --nproc_per_node=8 scripts/train.py experiment=mopa_settable ...   # DDP (FSDP: train.distributed=fsdp)

Writes RUN_DIR/checkpoints/{step_N,last}/ (policy + optimizer/scheduler/sampler/RNG state),
RUN_DIR/logs/ (TorchRL logger: csv by default) and RUN_DIR/config.json.
"""

from __future__ import annotations

from typing import Any

import hydra

from mopa_rl.train.config import register_train_configs
from mopa_rl.train.loop import train

register_train_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="train")
def main(cfg: Any) -> None:
    result = train(cfg)
    print(
        f"[train] {result.steps} steps, final loss {result.final_loss:.4f}, "
        f"{result.samples_per_s:.1f} samples/s, data wait {100 * result.data_wait_share:.1f}% of the time; "
        f"checkpoint {result.last_checkpoint}"
    )


if __name__ == "__main__":
    main()
