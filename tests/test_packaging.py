"""Packaging: every package folder is installed, and no top-level `envs` module leaks out."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _package_dirs() -> dict[str, Path]:
    """Dotted package name -> folder, following pyproject's package-dir mapping."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found: dict[str, Path] = {}
    for prefix, folder in cfg["package-dir"].items():
        base = ROOT / folder
        for init in base.rglob("__init__.py"):
            rel = init.parent.relative_to(base)
            name = ".".join([prefix, *rel.parts]) if rel.parts else prefix
            found[name] = init.parent
    return found


def test_every_package_folder_is_listed_in_pyproject() -> None:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    on_disk = set(_package_dirs())
    assert on_disk - listed == set(), "add these to [tool.setuptools] packages in pyproject.toml"
    assert listed - on_disk == set(), "these listed packages have no folder with __init__.py"
    assert "envs" not in listed and not any(p.startswith("envs.") for p in listed)


def test_envs_installs_as_mopa_rl_envs() -> None:
    import mopa_rl.envs

    assert Path(mopa_rl.envs.__file__).resolve().parent == ROOT / "envs"
    assert Path(mopa_rl.__file__).resolve().parent == ROOT / "mopa_rl"
