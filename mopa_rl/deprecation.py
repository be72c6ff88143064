"""Old spellings of renamed config keys and values: accepted, with a warning naming the new one.

MiniHAB's privileged scripted policies were once called "experts"; they are now *demonstrators*,
so that "expert" means only the paper's Mixture-of-Transformers expert streams. The old keys
(``with_expert=``, ``expert_dims=``, ``expert_prob=``, ``policy=expert``, ``labels=expert``) keep
working through :func:`rename_field` and :func:`renamed`, which emit a :class:`RenamedWarning`.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

__all__ = ["RenamedWarning", "rename_field", "renamed"]


class RenamedWarning(DeprecationWarning):
    """A deprecated config key or value was used; the message names its new spelling."""


# A DeprecationWarning is hidden outside __main__ by default; these are meant for whoever typed the
# command line, so show them (once per place).
warnings.filterwarnings("default", category=RenamedWarning)


def renamed(old: str, new: str, stacklevel: int = 3) -> None:
    """Warn that ``old`` (a key or ``key=value``) is deprecated in favour of ``new``."""
    warnings.warn(
        f"{old} is deprecated, use {new} (MiniHAB's scripted experts are now called "
        "demonstrators; 'expert' means the MoT expert streams)",
        RenamedWarning,
        stacklevel=stacklevel,
    )


def rename_field(cfg: Any, old: str, new: str, unset: Any = None) -> None:
    """Move the deprecated field ``old`` of ``cfg`` (set unless it is ``unset``) to ``new``, with a
    :class:`RenamedWarning`. Both given at once is an error."""
    value = getattr(cfg, old)
    if value is unset:
        return
    current = getattr(cfg, new)
    if current != _default(cfg, new) and current != value:
        raise ValueError(f"{old}= (deprecated) and {new}= both given: keep {new}= only")
    renamed(f"{old}=", f"{new}=", stacklevel=4)
    setattr(cfg, new, value)
    setattr(cfg, old, unset)


def _default(cfg: Any, name: str) -> Any:
    """The dataclass default of field ``name`` (``None`` when it has none)."""
    for f in dataclasses.fields(cfg):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
    return None
