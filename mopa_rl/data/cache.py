"""On-disk cache of converted buffers: source fingerprints, keys, and crash-safe builds.

A cache entry is the folder ``<cache_dir>/<pathset>-<content>``:

- ``pathset`` hashes the resolved source paths and the conversion parameters (cameras,
  embodiment, format version): it names "this suite, converted this way";
- ``content`` hashes each source's h5 size and mtime and its json's size, mtime and SHA-256
  digest: when a file changes, the key changes and the buffer is rebuilt.

A build runs in ``<cache_dir>/.build-<key>-<random>`` and becomes the entry by one atomic
``rename`` after every file is written and fsynced, so a conversion killed at any point (SIGKILL
included) leaves only a ``.build-*`` folder that no run ever reads. Builds of one key are serialised
by an ``flock`` (released by the kernel when its holder dies); whoever holds it deletes leftover
``.build-<key>-*`` folders, and, once a new entry is committed, older entries of the same pathset
(earlier versions of the same files), which nothing would use again.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mopa_rl.data.errors import DemoFormatError

__all__ = [
    "FORMAT_VERSION",
    "SourceFingerprint",
    "cache_key",
    "default_cache_dir",
    "ensure_cache_entry",
    "fingerprint",
    "resolve_sources",
]

#: Bumped whenever the stored layout changes, so old entries are never misread.
FORMAT_VERSION = 1
META_FILE = "meta.json"


def default_cache_dir() -> Path:
    """``$MOPA_RL_DATA_CACHE`` or ``~/.cache/mopa_rl/demos``."""
    return Path(os.environ.get("MOPA_RL_DATA_CACHE", "~/.cache/mopa_rl/demos")).expanduser()


def resolve_sources(paths: str | Path | Sequence[str | Path]) -> list[Path]:
    """Absolute ``.h5`` files from files and folders (searched recursively, sorted).

    A writer's in-progress ``<name>.parts/`` folders are skipped: they are not demonstrations yet.
    """
    items = [paths] if isinstance(paths, str | Path) else list(paths)
    if not items:
        raise ValueError("no demonstration paths given")
    found: list[Path] = []
    for item in items:
        p = Path(item).expanduser().resolve()
        if p.is_dir():
            files = sorted(
                f for f in p.rglob("*.h5") if not any(q.name.endswith(".parts") for q in f.parents)
            )
            if not files:
                raise FileNotFoundError(f"{p}: folder holds no .h5 demonstration files")
            found.extend(files)
        elif p.is_file():
            found.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such demonstration file or folder")
    return list(dict.fromkeys(found))


@dataclass(frozen=True)
class SourceFingerprint:
    """What identifies one source's content for the cache key."""

    path: str
    size: int
    mtime_ns: int
    json_size: int
    json_mtime_ns: int
    json_sha256: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def fingerprint(h5_path: Path) -> SourceFingerprint:
    json_path = h5_path.with_suffix(".json")
    if not json_path.is_file():
        raise DemoFormatError(json_path, "missing json sidecar (expected next to the .h5 file)")
    h5_stat, json_stat = h5_path.stat(), json_path.stat()
    return SourceFingerprint(
        path=str(h5_path),
        size=h5_stat.st_size,
        mtime_ns=h5_stat.st_mtime_ns,
        json_size=json_stat.st_size,
        json_mtime_ns=json_stat.st_mtime_ns,
        json_sha256=hashlib.sha256(json_path.read_bytes()).hexdigest(),
    )


def _digest(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def cache_key(fingerprints: Sequence[SourceFingerprint], params: Mapping[str, Any]) -> str:
    """``<pathset>-<content>`` (see the module docstring)."""
    pathset = _digest(
        {"paths": [f.path for f in fingerprints], "params": dict(params), "format": FORMAT_VERSION}
    )
    return f"{pathset}-{_digest([f.to_dict() for f in fingerprints])}"


@contextmanager
def _key_lock(root: Path, key: str) -> Iterator[None]:
    fd = os.open(root / f".{key}.lock", os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # blocks while another process builds this key
        yield
    finally:
        os.close(fd)


def _is_valid_entry(entry: Path, key: str) -> bool:
    try:
        meta = json.loads((entry / META_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return meta.get("key") == key and meta.get("format_version") == FORMAT_VERSION


def _fsync_tree(root: Path) -> None:
    for path in [*root.rglob("*"), root]:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def ensure_cache_entry(
    root: Path, key: str, build: Callable[[Path], None], *, rebuild: bool = False
) -> tuple[Path, bool]:
    """The committed entry for ``key``, building it with ``build(tmp_dir)`` if needed.

    Returns ``(entry, built)``; ``built`` tells whether this call converted the sources.
    """
    root.mkdir(parents=True, exist_ok=True)
    entry = root / key
    with _key_lock(root, key):
        for stale in root.glob(f".build-{key}-*"):
            shutil.rmtree(stale, ignore_errors=True)  # a killed build: nobody else can own it now
        if not rebuild and _is_valid_entry(entry, key):
            return entry, False
        tmp = root / f".build-{key}-{uuid.uuid4().hex[:8]}"
        tmp.mkdir()
        try:
            build(tmp)
            _fsync_tree(tmp)
            if entry.exists():
                shutil.rmtree(entry)
            tmp.rename(entry)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        pathset = key.split("-")[0]
        for old in root.glob(f"{pathset}-*"):
            if old != entry and old.is_dir():
                shutil.rmtree(old, ignore_errors=True)
    return entry, True
