"""Errors and warnings raised while reading demonstration files.

Every error names the file, the trajectory and the key it concerns, so that a bad episode among
thousands can be found without a debugger.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

__all__ = ["DemoFormatError", "HeldActionWarning"]


class DemoFormatError(ValueError):
    """A demonstration file does not match the MS-HAB / ManiSkill trajectory format.

    Attributes:
        path: the offending file (``.h5`` or ``.json``).
        traj: the trajectory group (``"traj_3"``), or ``None`` for file-level problems.
        key: the dataset or json field inside the trajectory (``"obs/agent/qpos"``), or ``None``.
        problem: what was found and what was expected.
    """

    def __init__(
        self, path: str | Path, problem: str, *, traj: str | None = None, key: str | None = None
    ) -> None:
        self.path = str(path)
        self.traj = traj
        self.key = key
        self.problem = problem
        where = "/".join(p for p in (traj, key) if p)
        super().__init__(f"{self.path}: {where}: {problem}" if where else f"{self.path}: {problem}")

    def __reduce__(self) -> tuple:
        # Picklable with its fields, so that a worker process can raise it to the parent.
        return (partial(DemoFormatError, traj=self.traj, key=self.key), (self.path, self.problem))


class HeldActionWarning(UserWarning):
    """Recorded actions drive entries the embodiment holds still (Fetch's head); they are dropped."""
