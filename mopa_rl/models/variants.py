"""The MoPA variants as data: the full model and the paper's component ablations (Table II).

One :class:`Variant` per name says everything that differs between them: how many query banks the
VLM reads into (two, one shared, none), which token streams each decoder stream may attend to,
and whether the query streams are updated in the decoder blocks. The model
(:mod:`~mopa_rl.models.queries`, :mod:`~mopa_rl.models.mot`), the analyses and the ablation
runner read these fields; none of them compares variant names. A new variant is one
:func:`register_variant` call plus one ``configs/model/variant/<name>.yaml`` (``variant: <name>``).

The bank-size sweep (paper RQ1: ``queries_4``, ``queries_16``) is not a variant of the model but
of ``queries_per_bank``; its config files set that field, and :func:`ablation_label` names the rows.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch

__all__ = [
    "BANK_SWEEP",
    "VARIANTS",
    "Variant",
    "ablation_configs",
    "ablation_label",
    "get_variant",
    "register_variant",
    "variant_names",
]

#: Rows attend to columns, streams in ``mot.STREAMS`` order (Q^Manip, Q^Mob, X^man, X^mob): each
#: query bank talks only to its matched action stream, and the two action streams to each other.
_MATCHED = ((1, 0, 1, 0), (0, 1, 0, 1), (1, 0, 1, 1), (0, 1, 1, 1))
#: ... and with both action streams reading both banks.
_ALL_BANKS = ((1, 0, 1, 0), (0, 1, 0, 1), (1, 1, 1, 1), (1, 1, 1, 1))


@dataclass(frozen=True)
class Variant:
    """One model variant.

    Attributes:
        name: the config value (``model.variant``).
        label: the paper's row name.
        banks: ``"dual"`` (a Manip and a Mobile bank of ``q`` each), ``"shared"`` (one bank of
            ``2q`` that both branches read) or ``"none"`` (both branches read the VLM's prefix
            states ``P`` themselves).
        all_banks_access: each action stream attends to both query streams (otherwise only to
            its matched one).
        query_updates: the query streams are updated in every decoder block (otherwise they only
            offer keys and values: fixed within each velocity evaluation).
    """

    name: str
    label: str
    banks: str = "dual"
    all_banks_access: bool = False
    query_updates: bool = True

    def __post_init__(self) -> None:
        if self.banks not in ("dual", "shared", "none"):
            raise ValueError(
                f"variant {self.name!r}: banks must be dual/shared/none, got {self.banks!r}"
            )

    def bank_sizes(self, queries_per_bank: int) -> tuple[int, ...]:
        """Token counts of the query banks appended after ``P`` (``()`` when there is none)."""
        return {
            "dual": (queries_per_bank, queries_per_bank),
            "shared": (2 * queries_per_bank,),
            "none": (),
        }[self.banks]

    def visibility(self) -> torch.Tensor:
        """``(4, 4)`` bool: which decoder stream (row) may attend to which (column)."""
        return torch.tensor(_ALL_BANKS if self.all_banks_access else _MATCHED, dtype=torch.bool)


VARIANTS: dict[str, Variant] = {}


def register_variant(variant: Variant) -> Variant:
    """Add ``variant`` to :data:`VARIANTS` (a name can be registered once)."""
    if variant.name in VARIANTS:
        raise ValueError(f"variant {variant.name!r} is already registered")
    VARIANTS[variant.name] = variant
    return variant


def variant_names() -> tuple[str, ...]:
    """Registered variant names, in registration order."""
    return tuple(VARIANTS)


def get_variant(name: str) -> Variant:
    """The registered variant ``name``; ``ValueError`` naming the known ones otherwise."""
    try:
        return VARIANTS[name]
    except KeyError:
        raise ValueError(f"variant must be one of {variant_names()}, got {name!r}") from None


register_variant(Variant("mopa", "MoPA w/ Queries per bank = 8"))
register_variant(Variant("direct_vlm", "Direct VLM Conditioning", banks="none"))
register_variant(Variant("shared_query", "Shared Query", banks="shared"))
register_variant(Variant("no_joint_attention", "w/o Joint Attention", query_updates=False))
register_variant(
    Variant("no_corresponding_access", "w/o Corresponding Query Access", all_banks_access=True)
)

#: the paper's bank-size sweep besides the default 8 (RQ1): ``configs/model/variant/queries_<q>``
BANK_SWEEP = (4, 16)
_BANK_SWEEP = re.compile(r"^queries_(\d+)$")


def ablation_configs() -> tuple[str, ...]:
    """The ablation table's rows, as ``+model/variant=`` config names: every registered variant,
    then the bank-size sweep."""
    return (*variant_names(), *(f"queries_{q}" for q in BANK_SWEEP))


def ablation_label(name: str) -> str:
    """The row name of an ablation config (``configs/model/variant/<name>.yaml``): a variant's
    paper label, ``queries_<q>`` as the bank-size sweep's row, anything else as given."""
    if name in VARIANTS:
        return VARIANTS[name].label
    sweep = _BANK_SWEEP.match(name)
    return f"MoPA w/ Queries per bank = {sweep.group(1)}" if sweep else name
