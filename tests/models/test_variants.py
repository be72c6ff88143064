"""Variants as data: the registry drives the model, every registered variant has its config file,
a new variant is one registry entry, and the paper's row names come from one place."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from mopa_rl.models import make_policy
from mopa_rl.models.variants import (
    BANK_SWEEP,
    VARIANTS,
    Variant,
    ablation_configs,
    ablation_label,
    get_variant,
    register_variant,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "model" / "variant"


def test_every_variant_has_its_config_file_and_every_file_is_known() -> None:
    files = {p.stem: yaml.safe_load(p.read_text()) for p in CONFIGS.glob("*.yaml")}
    for name in VARIANTS:
        assert files[name]["variant"] == name, f"configs/model/variant/{name}.yaml"
    sweep = {f"queries_{q}": q for q in BANK_SWEEP}
    for name, body in files.items():
        assert name in VARIANTS or body == {"queries_per_bank": sweep[name]}, name
    assert set(ablation_configs()) == set(files)
    assert ablation_configs()[0] == "mopa"  # the reference row first


def test_paper_row_names() -> None:
    assert ablation_label("direct_vlm") == "Direct VLM Conditioning"
    assert ablation_label("no_corresponding_access") == "w/o Corresponding Query Access"
    assert ablation_label("queries_16") == "MoPA w/ Queries per bank = 16"
    assert ablation_label("mopa") == "MoPA w/ Queries per bank = 8"
    assert ablation_label("something_else") == "something_else"


def test_unknown_variants_are_refused_naming_the_registered_ones(config_factory) -> None:
    with pytest.raises(ValueError, match=r"variant must be one of \('mopa', .*got 'bogus'"):
        config_factory(variant="bogus")
    with pytest.raises(ValueError, match="banks must be dual/shared/none"):
        Variant("x", "X", banks="three")
    with pytest.raises(ValueError, match="already registered"):
        register_variant(Variant("mopa", "again"))


def test_a_new_variant_is_one_registry_entry(config_factory) -> None:
    """A variant the model code has never heard of: one shared bank whose states stay fixed and
    that both action streams read. Bank sizes, mask and decoder follow from the entry alone."""
    name = "test_shared_fixed"
    register_variant(
        Variant(name, "Test", banks="shared", all_banks_access=True, query_updates=False)
    )
    try:
        torch.manual_seed(0)
        policy = make_policy(config_factory(variant=name, queries_per_bank=3))
        assert policy.perception.bank_names == ("shared_queries",)
        assert policy.perception.shared_queries.shape[0] == 6
        decoder = policy.action_head.decoder
        assert not any(b.streams[0].update or b.streams[1].update for b in decoder.blocks)
        assert torch.equal(decoder.visibility, get_variant("no_corresponding_access").visibility())
    finally:
        del VARIANTS[name]


def test_parameter_names_are_stable(config_factory) -> None:
    """Checkpoints address the banks by name: ``manip_queries`` / ``mobile_queries`` (two banks),
    ``shared_queries`` (one)."""
    torch.manual_seed(0)
    names = {n for n, _ in make_policy(config_factory()).named_parameters()}
    assert {"perception.manip_queries", "perception.mobile_queries"} <= names
    torch.manual_seed(0)
    shared = {n for n, _ in make_policy(config_factory(variant="shared_query")).named_parameters()}
    assert "perception.shared_queries" in shared and "perception.manip_queries" not in shared
