"""Training throughput on CPU with the tiny preset, and the share of step time spent waiting for data.

Writes a small MS-HAB-format demo set (synthetic episodes with 128x128 images, or ``data_dir``),
then runs ``mopa_rl.train.loop.train`` for ``steps`` steps with the demo buffer's background
prefetch off and on, and prints a markdown table.

    python scripts/bench/train.py                        # defaults
    python scripts/bench/train.py steps=100 batch_size=64 data_dir=quickstart_out/demos
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf


@dataclass
class BenchTrainConfig:
    steps: int = 60
    batch_size: int = 64
    prefetch: list[int] = field(default_factory=lambda: [0, 1])
    data_dir: str | None = None
    """Demo folder to use; null writes synthetic demos (8 episodes of 150 steps)."""
    threads: int = 0
    """torch threads (0: default)."""
    image_shift: int = 0
    """train.image_shift of the measured runs (random-shift augmentation; 0: off)."""
    vision_attention: list[str] = field(default_factory=lambda: ["packed"])
    """Vision-tower attention of the measured runs: packed (one SDPA call for all images, the
    default) and/or per_image (transformers' loop, one call per image)."""
    out: str = "bench_out/train"


ConfigStore.instance().store(name="bench_train_schema", node=BenchTrainConfig)


def _synthetic_demos(root: Path) -> Path:
    from mopa_rl.data.synthetic import write_synthetic_file

    demos = root / "demos"
    write_synthetic_file(
        demos / "pick_apple.h5", [150] * 4, seed=1, instruction="pick up the apple"
    )
    write_synthetic_file(
        demos / "place_bowl.h5", [150] * 4, seed=2, instruction="place the bowl on the table"
    )
    return demos


def _run(
    bench: BenchTrainConfig, demos: Path, work: Path, prefetch: int, attention: str
) -> dict[str, Any]:
    from mopa_rl.train.config import TrainConfig
    from mopa_rl.train.loop import train

    cfg = TrainConfig(out=str(work / f"run_{len(list(work.glob('run_*')))}_prefetch{prefetch}"))
    cfg.data.dir, cfg.data.cache_dir = str(demos), str(work / "cache")
    cfg.data.batch_size, cfg.data.prefetch = bench.batch_size, prefetch
    cfg.train.steps, cfg.train.checkpoint_every, cfg.train.log_every = bench.steps, 10**9, 10**9
    cfg.train.device, cfg.train.progress, cfg.train.threads = "cpu", False, bench.threads
    cfg.train.image_shift = bench.image_shift
    cfg.optim.warmup_steps = 10
    cfg.model.backbone.packed_vision_attention = attention == "packed"
    result = train(cfg)
    return {
        "prefetch": prefetch,
        "vision_attention": attention,
        "batch_size": bench.batch_size,
        "steps": result.steps,
        "samples_per_s": result.samples_per_s,
        "step_ms": 1000 * bench.batch_size / result.samples_per_s,
        "data_wait_share": result.data_wait_share,
    }


@hydra.main(version_base="1.3", config_path="../../configs", config_name="bench_train")
def main(dcfg: Any) -> None:
    bench: BenchTrainConfig = OmegaConf.to_object(dcfg)
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        work = Path(tmp)
        demos = Path(bench.data_dir) if bench.data_dir else _synthetic_demos(work)
        bad = sorted(set(bench.vision_attention) - {"packed", "per_image"})
        if bad:
            raise ValueError(f"vision_attention={bad}: expected packed and/or per_image")
        rows = [
            _run(bench, demos, work, p, a) for a in bench.vision_attention for p in bench.prefetch
        ]
    lines = [
        f"tiny MoPA, CPU, {torch.get_num_threads()} torch threads, batch {bench.batch_size}, {bench.steps} steps",
        "",
        "| vision attention | prefetch | samples/s | ms/step | waiting for data |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['vision_attention']} | {r['prefetch']} | {r['samples_per_s']:.1f} | {r['step_ms']:.0f} | {100 * r['data_wait_share']:.1f}% |"
        )
    table = "\n".join(lines)
    print("\n" + table)
    out = Path(bench.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_train.md").write_text(table + "\n")
    (out / "bench_train.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
