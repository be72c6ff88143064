"""Demonstrations: ManiSkill / MS-HAB trajectory readers, memory-mapped replay buffers, chunk
sampling, normalization.

Entry points: :func:`make_demo_buffer` (convert once, cache, sample VLA chunks; any ManiSkill
``RecordEpisode`` file, its layout from :func:`resolve_source_layout`),
:class:`MSHABReader` / :class:`MSHABTrajectoryWriter` (the trajectory file format).
"""

from mopa_rl.data.buffer import DemoReplayBuffer
from mopa_rl.data.errors import DemoFormatError, HeldActionWarning
from mopa_rl.data.factory import make_demo_buffer, open_demo_buffer
from mopa_rl.data.metadata import DemoMetadata, EpisodeTable
from mopa_rl.data.mshab_reader import Episode, MSHABReader
from mopa_rl.data.mshab_writer import MSHABTrajectoryWriter
from mopa_rl.data.sampler import DemoSampler
from mopa_rl.data.schema import (
    EPISODE_ID_KEY,
    INSTRUCTION_ID_KEY,
    SKILL_ID_KEY,
    STEP_INDEX_KEY,
    StateBlock,
    StateLayout,
)
from mopa_rl.data.source_layout import SourceLayout, resolve_source_layout
from mopa_rl.data.stats import StreamingStats

__all__ = [
    "EPISODE_ID_KEY",
    "INSTRUCTION_ID_KEY",
    "SKILL_ID_KEY",
    "STEP_INDEX_KEY",
    "DemoFormatError",
    "DemoMetadata",
    "DemoReplayBuffer",
    "DemoSampler",
    "Episode",
    "EpisodeTable",
    "HeldActionWarning",
    "MSHABReader",
    "MSHABTrajectoryWriter",
    "SourceLayout",
    "StateBlock",
    "StateLayout",
    "StreamingStats",
    "make_demo_buffer",
    "open_demo_buffer",
    "resolve_source_layout",
]
