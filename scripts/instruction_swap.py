"""The instruction-swap probe: does a checkpoint's action depend on its instruction?

    python scripts/instruction_swap.py checkpoint=RUN_DIR data_dir=DEMOS frames=512 out=DIR

``frames`` demo frames (drawn with ``seed``) are predicted with their own instruction and with each
other instruction of the demo set, from the same starting noise; both predictions are compared with
the demonstrator's chunk of the frame (mopa_rl.analysis.conditioning). A ratio near 1 and a change
near 0 mean the policy acts from the observation alone: one policy for a suite needs more.
Writes DIR/instruction_swap.json and .md and prints the table.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf


@dataclass
class InstructionSwapConfig:
    checkpoint: str | None = None
    """A training run directory, a checkpoint directory or a policy directory."""
    data_dir: str | None = None
    """Folder of .h5 demo files (at least two instructions)."""
    cache_dir: str | None = None
    """Converted-demo cache (null: the training default)."""
    frames: int = 512
    seed: int = 0
    """Seeds the frame draw and the starting noise."""
    batch_size: int = 32
    ema: bool = True
    device: str = "cpu"
    out: str = MISSING


ConfigStore.instance().store(name="instruction_swap_schema", node=InstructionSwapConfig)


@hydra.main(version_base="1.3", config_path="../configs", config_name="instruction_swap")
def main(dcfg: Any) -> None:
    cfg: InstructionSwapConfig = OmegaConf.to_object(dcfg)
    from mopa_rl.analysis.conditioning import instruction_swap, swap_table
    from mopa_rl.analysis.sources import demo_batches, load_policy, open_demos, pick_rows

    policy, ckpt = load_policy(cfg.checkpoint, ema=cfg.ema, device=cfg.device)
    buffer = open_demos(cfg.data_dir, policy.cameras, cfg.cache_dir)
    if len(buffer.instructions) < 2:
        raise ValueError(
            f"data_dir={cfg.data_dir!r} holds one instruction ({buffer.instructions}): the probe "
            "swaps in another skill's, so it needs demos of at least two"
        )
    rows = pick_rows(len(buffer), count=cfg.frames, seed=cfg.seed)
    result = instruction_swap(
        policy, demo_batches(buffer, rows, cfg.batch_size), buffer.instructions, seed=cfg.seed
    )
    table = swap_table(result)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "settings": {**asdict(cfg), "checkpoint": str(ckpt)},
        "rows": [{**asdict(r), "ratio": r.ratio} for r in result],
    }
    for name, text in (
        ("instruction_swap.json", json.dumps(doc, indent=1)),
        ("instruction_swap.md", table),
    ):
        tmp = out / f".{name}.tmp"
        tmp.write_text(text)
        tmp.replace(out / name)
    print("\n" + table)
    print(f"[instruction_swap] {len(rows)} frames of {ckpt}; wrote {out / 'instruction_swap.json'}")


if __name__ == "__main__":
    main()
