"""Import a LeRobot v3.0 dataset into the demo-buffer cache that training reads.

    python scripts/lerobot_import.py src=lerobot/minihab_drawer
    python scripts/lerobot_import.py src=DIR embodiment=fetch +camera_map.fetch_head=top +camera_map.fetch_hand=wrist
    python scripts/train.py experiment=quickstart data.dir=DIR out=RUN    # trains on it directly

Converts once (cached like trajectory files; a rerun reuses the entry) and prints what the buffer
holds. Cameras, state and action widths are read from the dataset's ``meta/info.json`` and checked
against the embodiment; a mismatch names the feature (docs/lerobot.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf


@dataclass
class LeRobotImportConfig:
    src: str = MISSING
    """The LeRobot dataset folder (holds meta/info.json)."""
    embodiment: str = "auto"
    """Registered embodiment (auto: the dataset's robot_type)."""
    cameras: list[str] | None = None
    """Cameras to store (null: the embodiment's; []: state only)."""
    camera_map: dict[str, str] = field(default_factory=dict)
    """Our camera -> dataset feature (observation.images.NAME or NAME) where names differ."""
    state_key: str = "observation.state"
    action_key: str = "action"
    action_space: str = "auto"
    """whole_body, native (reduced with the embodiment) or auto (by width)."""
    backend: str = "pyarrow"
    """pyarrow (ours) or lerobot (the lerobot package, when installed)."""
    cache_dir: str | None = None
    """Converted-demo cache (null: the training default)."""
    rebuild: bool = False
    progress: bool = True


ConfigStore.instance().store(name="lerobot_import_schema", node=LeRobotImportConfig)


@hydra.main(version_base="1.3", config_path="../configs", config_name="lerobot_import")
def main(dcfg: Any) -> None:
    cfg: LeRobotImportConfig = OmegaConf.to_object(dcfg)
    from mopa_rl.data import make_demo_buffer
    from mopa_rl.data.lerobot_format import read_info

    read_info(Path(cfg.src).expanduser())  # a clear error unless src is a LeRobot dataset
    mapping = {
        "cameras": cfg.camera_map,
        "state_key": cfg.state_key,
        "action_key": cfg.action_key,
        "action_space": cfg.action_space,
    }
    buffer = make_demo_buffer(
        cfg.src,
        embodiment=cfg.embodiment,
        cameras=cfg.cameras,
        lerobot_mapping=mapping,
        lerobot_backend=cfg.backend,
        cache_dir=cfg.cache_dir,
        rebuild=cfg.rebuild,
        progress=cfg.progress,
    )
    meta = buffer.meta
    print(
        f"[lerobot_import] {len(meta.episodes)} episodes, {meta.num_frames} frames, cameras "
        f"{list(meta.cameras)} {meta.image_hw}, state {meta.state_dim}, action {meta.action_dim} "
        f"({meta.embodiment}), {len(meta.instructions)} instructions; "
        f"{'converted' if meta.built else 'cached'} at {meta.path}"
    )


if __name__ == "__main__":
    main()
