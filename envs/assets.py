"""ManiSkill's asset folder: kept inside the project, checked before an env is built.

ManiSkill reads ``MS_ASSET_DIR`` once, when ``mani_skill`` is first imported, so this module must be
imported before it (``mopa_rl.envs`` does). Envs whose assets are missing would otherwise prompt
interactively (an ``EOFError`` without a terminal) or download and, when that fails, leave empty
folders that later pass ManiSkill's exists-check and fail with a misleading ``FileNotFoundError``.
We check first and raise :class:`MissingAssetsError`; nothing is ever downloaded here.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["MissingAssetsError", "asset_root", "check_maniskill_assets", "default_asset_dir"]

_REPO_ROOT = Path(__file__).resolve().parents[1]


class MissingAssetsError(FileNotFoundError):
    """Assets an env needs are not on disk; the message lists them and how to get them."""


def default_asset_dir() -> Path:
    """``<repo>/.maniskill`` for a source checkout, else ManiSkill's own default ``~/.maniskill``."""
    if (_REPO_ROOT / "pyproject.toml").is_file():
        return _REPO_ROOT / ".maniskill"
    return Path.home() / ".maniskill"


# Set before mani_skill is imported anywhere in this process.
os.environ.setdefault("MS_ASSET_DIR", str(default_asset_dir()))


def asset_root() -> Path:
    """The folder ManiSkill actually uses for non-package data (``$MS_ASSET_DIR/data``)."""
    import mani_skill

    return Path(mani_skill.ASSET_DIR)


def _is_empty_tree(path: Path) -> bool:
    return path.is_dir() and not any(p.is_file() for p in path.rglob("*"))


def check_maniskill_assets(env_id: str) -> None:
    """Raise :class:`MissingAssetsError` if ManiSkill env ``env_id`` needs assets that are absent.

    A folder that exists but holds no file (left by a failed download) counts as absent.
    """
    from mani_skill.utils import assets
    from mani_skill.utils.registration import REGISTERED_ENVS

    spec = REGISTERED_ENVS.get(env_id)
    if spec is None:
        return
    missing: list[tuple[str, Path]] = []
    for asset_id in spec.asset_download_ids or []:
        ids = (
            assets.expand_data_group_into_individual_data_source_ids(asset_id)
            if asset_id in assets.DATA_GROUPS
            else [asset_id]
        )
        for source_id in ids:
            source = assets.DATA_SOURCES[source_id]
            path = Path(source.output_dir) / source.target_path
            if not path.exists() or _is_empty_tree(path):
                missing.append((source_id, path))
    if missing:
        listing = "\n".join(f"  - {sid}: expected at {path}" for sid, path in missing)
        ids = " ".join(sid for sid, _ in missing)
        raise MissingAssetsError(
            f"ManiSkill env {env_id!r} needs assets that are not on disk:\n{listing}\n"
            f"Nothing is downloaded automatically. On a machine with network access run "
            f"`MS_ASSET_DIR={Path(os.environ['MS_ASSET_DIR'])} python -m mani_skill.utils.download_asset "
            f"{ids}` (or copy an existing asset folder there). Remove any empty folder listed above "
            f"first."
        )
