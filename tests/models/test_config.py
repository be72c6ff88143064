"""Hydra presets mirror the config dataclasses; bad configs fail at start-up."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from mopa_rl.models import PolicyConfig, register_configs
from mopa_rl.models.config import DecoderConfig, to_policy_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture(scope="module")
def hydra_compose():
    register_configs()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        yield lambda *overrides: compose(overrides=list(overrides)).model


def test_tiny_yaml_is_the_dataclass_default(hydra_compose) -> None:
    assert to_policy_config(hydra_compose("+model=tiny")) == PolicyConfig()


@pytest.mark.parametrize(
    ("override", "field", "value"),
    [
        ("direct_vlm", "variant", "direct_vlm"),
        ("shared_query", "variant", "shared_query"),
        ("no_joint_attention", "variant", "no_joint_attention"),
        ("no_corresponding_access", "variant", "no_corresponding_access"),
        ("queries_4", "queries_per_bank", 4),
        ("queries_16", "queries_per_bank", 16),
    ],
)
def test_ablation_presets(hydra_compose, override, field, value) -> None:
    cfg = to_policy_config(hydra_compose("+model=tiny", f"+model/variant={override}"))
    assert getattr(cfg, field) == value


def test_2b_presets(hydra_compose) -> None:
    with pytest.raises(Exception, match="pretrained_dir"):
        to_policy_config(hydra_compose("+model=qwen3vl_2b"))
    cfg = to_policy_config(hydra_compose("+model=qwen3vl_2b", "model.backbone.pretrained_dir=/x"))
    assert (cfg.backbone.preset, cfg.backbone.dtype, cfg.backbone.resize_to) == (
        "qwen3vl-2b",
        "bfloat16",
        256,
    )
    random = to_policy_config(hydra_compose("+model=qwen3vl_2b_random"))
    assert random.backbone.preset == "qwen3vl-2b-random" and random.decoder == cfg.decoder


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"variant": "foo"}, "variant must be one of"),
        ({"backbone": {"hiden_size": 3}}, "hiden_size"),
        ({"n_exec": 5}, r"n_exec must be in \[1, chunk_size=4\]"),
        ({"backbone": {"preset": "qwen3vl-7b"}}, "backbone.preset must be one of"),
        ({"image_size": [128]}, r"image_size must be \[H, W\]"),
    ],
)
def test_bad_configs_fail(data, message) -> None:
    with pytest.raises(Exception, match=message):
        to_policy_config(data)


def test_decoder_width_must_split_into_heads() -> None:
    with pytest.raises(
        ValueError, match=r"decoder.width \(60\) must be divisible by decoder.num_heads \(8\)"
    ):
        DecoderConfig(width=60, num_heads=8)


def test_image_size_must_patchify(config_factory) -> None:
    from mopa_rl.models import make_policy

    with pytest.raises(ValueError, match="multiple of patch x merge = 32"):
        make_policy(PolicyConfig(image_size=[100, 100]))
