"""Export demonstrations (trajectory files, or the demo buffer built from them) as a LeRobot dataset.

    python scripts/lerobot_export.py src=demos out=lerobot/minihab_drawer
    python scripts/lerobot_export.py src=demos out=DIR images=video          # lossless mp4 per camera
    python scripts/lerobot_export.py src=demos out=DIR images=video lossless_video=false  # H.264 yuv420p

Writes a LeRobot v3.0 dataset (docs/lerobot.md): cameras as ``observation.images.<camera>``
(PNG in parquet by default: exact), ``observation.state``, the whole-body ``action``, the
instruction as the task, ``next.done/success/terminated/truncated/fail``. The folder appears
complete or not at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf


@dataclass
class LeRobotExportConfig:
    src: str = MISSING
    """A folder of .h5 + .json trajectory files (scripts/make_demos.py output) or one .h5 file."""
    out: str = MISSING
    """The LeRobot dataset folder to write."""
    fps: int = 20
    """Recording rate (MS-HAB and MiniHAB control at 20 Hz)."""
    images: str = "image"
    """image: PNG bytes in the parquet files (exact); video: one mp4 per episode and camera."""
    lossless_video: bool = True
    """With images=video: H.264 RGB at qp 0 (exact); false: H.264 yuv420p (lossy, smaller)."""
    cameras: list[str] | None = None
    """Cameras to export (null: the embodiment's)."""
    embodiment: str | None = None
    """Embodiment of the trajectory files (null: the demo-buffer default)."""
    cache_dir: str | None = None
    """Converted-demo cache (null: the training default)."""
    overwrite: bool = False
    progress: bool = True


ConfigStore.instance().store(name="lerobot_export_schema", node=LeRobotExportConfig)


@hydra.main(version_base="1.3", config_path="../configs", config_name="lerobot_export")
def main(dcfg: Any) -> None:
    cfg: LeRobotExportConfig = OmegaConf.to_object(dcfg)
    if cfg.images not in ("image", "video"):
        raise ValueError(f"images={cfg.images!r}: expected image or video")
    # Imported here: torch and torchrl take seconds, a bad setting should not wait for them.
    from mopa_rl.data.lerobot_export import export_lerobot
    from mopa_rl.data.lerobot_reader import LeRobotDatasetReader

    kwargs = {"cache_dir": cfg.cache_dir, "cameras": cfg.cameras}
    if cfg.embodiment is not None:
        kwargs["embodiment"] = cfg.embodiment
    out = export_lerobot(
        cfg.src,
        cfg.out,
        fps=cfg.fps,
        images=cfg.images,
        lossless_video=cfg.lossless_video,
        overwrite=cfg.overwrite,
        progress=cfg.progress,
        **kwargs,
    )
    reader = LeRobotDatasetReader(out)
    print(
        f"[lerobot_export] {len(reader.episodes)} episodes, {reader.num_frames} frames, "
        f"{len(reader.tasks)} tasks -> {out}"
    )


if __name__ == "__main__":
    main()
