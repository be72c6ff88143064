"""Query attention maps: where each query bank looks in the head and hand camera images.

    python scripts/attention_maps.py checkpoint=RUN_DIR data_dir=DEMOS frames=4 out=DIR
    python scripts/attention_maps.py checkpoint=RUN_DIR source=sim skill=MiniHAB-PickApple-v0 \\
        steps=40 frames=4 out=DIR
    python scripts/attention_maps.py checkpoint=RUN_DIR data_dir=DEMOS layers=[-1] out=DIR

Frames come from a demo dataset (``source=demos``: ``frames`` rows drawn with ``seed``) or from a
rollout of the policy in MiniHAB (``source=sim``: the ``seed``-th held-out evaluation episode,
``frames`` observations evenly spaced over ``steps`` steps). The maps are the backbone's own
attention probabilities (eager attention of the Qwen3-VL text decoder), the mean over all heads
and over ``layers`` (null: every text layer) and over each bank's query tokens, on each camera's
merged patch tokens; see :mod:`mopa_rl.analysis.attention` for what the banks are per variant.

Writes DIR/frame_NNN.png (per camera: Mobile | RGB | Manip), DIR/attention_maps.npy
``(frame, branch [mobile, manip], camera, row, col)``, DIR/frames.npy and DIR/attention.json.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf


@dataclass
class AttentionMapsConfig:
    checkpoint: str | None = None
    """A training run directory, a checkpoint directory or a policy directory."""
    source: str = "demos"
    """demos (frames of data_dir) | sim (a rollout of the policy in skill)."""
    data_dir: str | None = None
    """Folder of .h5 demo files (source=demos)."""
    cache_dir: str | None = None
    """Converted-demo cache (null: the training default)."""
    skill: str = "MiniHAB-PickApple-v0"
    """MiniHAB env id (source=sim)."""
    steps: int = 40
    """Rollout length (source=sim)."""
    frames: int = 4
    """Frames analysed (one figure each)."""
    seed: int = 0
    """demos: seeds the frame draw; sim: which held-out evaluation episode."""
    layers: list[int] | None = None
    """Text layers averaged (negative: from the end); null: all."""
    batch_size: int = 8
    ema: bool = True
    """Use the checkpoint's EMA weights when it has them."""
    device: str = "cpu"
    out: str = MISSING


ConfigStore.instance().store(name="attention_maps_schema", node=AttentionMapsConfig)


def _frames(cfg: AttentionMapsConfig, policy: Any) -> Any:
    """The :class:`~mopa_rl.analysis.sources.Frames` to analyse."""
    from mopa_rl.analysis.sources import Frames, demo_batches, open_demos, pick_rows, sim_frames

    if cfg.source == "sim":
        return sim_frames(policy, cfg.skill, steps=cfg.steps, frames=cfg.frames, seed=cfg.seed)
    buffer = open_demos(cfg.data_dir, policy.cameras, cfg.cache_dir)
    rows = pick_rows(len(buffer), count=cfg.frames, seed=cfg.seed)
    ((td, info),) = demo_batches(buffer, rows, len(rows))
    return Frames(td, info)


@hydra.main(version_base="1.3", config_path="../configs", config_name="attention_maps")
def main(dcfg: Any) -> None:
    cfg: AttentionMapsConfig = OmegaConf.to_object(dcfg)
    if cfg.source not in ("demos", "sim"):
        raise ValueError(f"source must be 'demos' or 'sim', got {cfg.source!r}")
    # Imported here: torch and transformers take seconds, a bad setting should not wait for them.
    from mopa_rl.analysis.attention import query_attention_maps
    from mopa_rl.analysis.reports import write_attention_report
    from mopa_rl.analysis.sources import load_policy

    policy, ckpt = load_policy(cfg.checkpoint, ema=cfg.ema, device=cfg.device)
    frames = _frames(cfg, policy)
    maps = query_attention_maps(policy, frames.td, layers=cfg.layers, batch_size=cfg.batch_size)
    settings = {**asdict(cfg), "checkpoint": str(ckpt), "variant": policy.cfg.variant}
    payload = write_attention_report(Path(cfg.out), frames, maps, settings)
    print(
        f"[attention_maps] {len(frames.info)} frame(s), variant {policy.cfg.variant}, banks "
        f"{payload['banks']}, layers {maps.layers} (mean over heads); wrote {cfg.out}/frame_*.png, "
        "attention_maps.npy, frames.npy, attention.json"
    )


if __name__ == "__main__":
    main()
