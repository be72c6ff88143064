"""Structured (Hydra) config of the demo buffer; ``configs/data/demo.yaml`` mirrors it."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from mopa_rl.data.buffer import DemoReplayBuffer
from mopa_rl.data.factory import make_demo_buffer

__all__ = ["DemoBufferConfig", "make_demo_buffer_from_config", "register_configs"]


@dataclass
class DemoBufferConfig:
    """Arguments of :func:`mopa_rl.data.make_demo_buffer`, one typed field each."""

    #: ``.h5`` demonstration files or folders of them (one file per skill).
    paths: list[str] = MISSING
    #: Action chunk length H.
    horizon: int = 4
    #: Converted-buffer cache (null: ``$MOPA_RL_DATA_CACHE`` or ``~/.cache/mopa_rl/demos``).
    cache_dir: str | None = None
    #: Rows per ``sample()``.
    batch_size: int = 64
    #: Cameras to store (null: the embodiment's).
    cameras: list[str] | None = None
    #: ``uniform`` over steps or ``skill_balanced``.
    sampling: str = "uniform"
    #: Seed of the sampling generator (offset it per DDP rank).
    seed: int = 0
    #: 1: sample the next batch in a background thread (0 or 1).
    prefetch: int = 0
    #: Folder for appended (DAgger) episodes (null: appending disabled).
    append_dir: str | None = None
    #: Capacity of each append shard, in rows.
    append_shard_rows: int = 50_000
    #: Share of each batch drawn from appended (online) rows; 0: all rows alike.
    appended_fraction: float = 0.0
    #: Embodiment registry name, or ``auto``: from the files' robot and control mode.
    embodiment: str = "fetch"
    #: ``auto`` (from the files), or ``mshab`` (the 42-D layout); docs/formats.md section 4.
    state_layout: str = "auto"
    #: Largest held (head) action accepted without a warning.
    held_tolerance: float = 1e-4
    #: Reservoir size for the percentile estimates.
    stats_reservoir: int = 131072
    #: Convert even if a valid cache entry exists.
    rebuild: bool = False
    #: Processes decoding the h5 files during a conversion (0: the calling process).
    num_workers: int = 0
    #: Progress bar while converting.
    progress: bool = True
    #: LeRobot dataset folders only (docs/lerobot.md): LeRobotMapping fields, e.g.
    #: ``{cameras: {fetch_head: top}, action_space: native}``.
    lerobot_mapping: dict[str, Any] = field(default_factory=dict)
    #: LeRobot dataset folders only: ``pyarrow`` (our reader) or ``lerobot`` (the lerobot package).
    lerobot_backend: str = "pyarrow"


def register_configs(store: ConfigStore | None = None) -> None:
    """Register :class:`DemoBufferConfig` as ``data/demo_schema`` (``configs/data/demo.yaml`` extends it)."""
    (store or ConfigStore.instance()).store(group="data", name="demo_schema", node=DemoBufferConfig)


def make_demo_buffer_from_config(cfg: DemoBufferConfig | DictConfig) -> DemoReplayBuffer:
    """:func:`make_demo_buffer` from a (validated) config."""
    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(DemoBufferConfig), cfg))
    return make_demo_buffer(**asdict(cfg))
