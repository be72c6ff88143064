"""Backbone presets: config checks, the 2B config without allocating it, local from_pretrained."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from transformers import Qwen3VLForConditionalGeneration

from mopa_rl.models import make_policy
from mopa_rl.models.backbone import (
    build_backbone,
    check_tokenizer_matches,
    load_backbone,
    qwen3vl_2b_config,
    tiny_qwen3vl_config,
    validate_qwen3vl_config,
)
from mopa_rl.models.config import BackboneConfig, DecoderConfig
from mopa_rl.models.tokenizer import SpecialIds, build_qwen_tokenizer


@pytest.fixture(scope="module")
def tokenizer():
    return build_qwen_tokenizer(1024)


def _tiny(tokenizer, **fields):
    cfg = dataclasses.replace(BackboneConfig(), **fields)
    return tiny_qwen3vl_config(cfg, SpecialIds.from_tokenizer(tokenizer), len(tokenizer))


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        (
            {"mrope_section": [4, 2, 1]},
            r"mrope_section=\[4, 2, 1\] must have 3 entries summing to head_dim/2 = 8",
        ),
        ({"mrope_section": [8]}, "mrope_section"),
        (
            {"deepstack_indexes": [0, 2]},
            r"deepstack_visual_indexes \[2\] are beyond the vision depth 2",
        ),
        ({"num_kv_heads": 3}, "num_key_value_heads"),
        ({"vision_position_grid": 0}, "num_position_embeddings=0 must be a positive square"),
    ],
)
def test_invalid_tiny_configs_raise(tokenizer, fields, message) -> None:
    with pytest.raises(ValueError, match=message):
        _tiny(tokenizer, **fields)


def test_checks_transformers_skips_on_any_config(tokenizer) -> None:
    config = _tiny(tokenizer)
    config.vision_config.out_hidden_size = 32
    with pytest.raises(
        ValueError, match=r"out_hidden_size=32 must equal text_config\.hidden_size=64"
    ):
        validate_qwen3vl_config(config)
    config = _tiny(tokenizer)
    config.image_token_id = 5000
    with pytest.raises(ValueError, match="image_token_id=5000 is outside vocab_size=1038"):
        validate_qwen3vl_config(config)


def test_tokenizer_backbone_mismatch_raises(tokenizer) -> None:
    config = _tiny(tokenizer)
    full_ids = SpecialIds(151643, 151644, 151645, 151652, 151653, 151655, 151656)  # Qwen3-VL's
    with pytest.raises(ValueError, match="disagree on special ids"):
        check_tokenizer_matches(config, full_ids, len(tokenizer))
    with pytest.raises(ValueError, match="embeds only"):
        check_tokenizer_matches(config, SpecialIds.from_tokenizer(tokenizer), 10**6)


def test_qwen3vl_2b_config_on_meta_device() -> None:
    config = qwen3vl_2b_config()
    text, vision = config.text_config, config.vision_config
    assert (text.hidden_size, text.num_hidden_layers, text.num_attention_heads) == (2048, 28, 16)
    assert (text.num_key_value_heads, text.head_dim, vision.depth) == (8, 128, 24)
    assert (vision.hidden_size, list(vision.deepstack_visual_indexes)) == (1024, [5, 11, 17])
    assert config.image_token_id == 151655 and config.vision_start_token_id == 151652
    model = build_backbone(config, BackboneConfig(dtype="bfloat16"), device="meta")
    params = list(model.parameters())
    assert all(p.is_meta for p in params)  # nothing allocated
    n = sum(p.numel() for p in params)
    assert 2.0e9 < n < 2.25e9, n  # "about 2.1B"
    assert params[0].dtype == torch.bfloat16


def test_local_from_pretrained_round_trip(tmp_path: Path, tokenizer) -> None:
    torch.manual_seed(0)
    source = Qwen3VLForConditionalGeneration(_tiny(tokenizer))  # what a released checkpoint is
    source.save_pretrained(tmp_path)
    tokenizer.save_pretrained(tmp_path)
    cfg = BackboneConfig(preset="qwen3vl-2b", pretrained_dir=str(tmp_path), freeze_vision=True)
    model, tok = load_backbone(cfg)
    expected = source.model.state_dict()
    loaded = model.state_dict()
    assert loaded.keys() == expected.keys()
    assert all(torch.equal(loaded[k], expected[k]) for k in expected)
    assert tok.encode("pick the apple") == tokenizer.encode("pick the apple")
    assert not any(p.requires_grad for p in model.visual.parameters())
    assert all(p.requires_grad for p in model.language_model.parameters())
    bf16, _ = load_backbone(dataclasses.replace(cfg, dtype="bfloat16", freeze_vision=False))
    assert next(bf16.parameters()).dtype == torch.bfloat16


def test_missing_pretrained_dir_raises(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"no config\.json"):
        load_backbone(BackboneConfig(preset="qwen3vl-2b", pretrained_dir=str(tmp_path)))
    with pytest.raises(ValueError, match=r"needs backbone\.pretrained_dir"):
        BackboneConfig(preset="qwen3vl-2b")


def test_freeze_backbone_keeps_query_banks_trainable(config_factory) -> None:
    cfg = config_factory()
    cfg.backbone.freeze_backbone = True
    torch.manual_seed(0)
    policy = make_policy(cfg)
    assert not any(p.requires_grad for p in policy.perception.backbone.parameters())
    assert policy.perception.manip_queries.requires_grad
    assert all(p.requires_grad for p in policy.action_head.parameters())


def test_2b_random_policy_builds_on_meta_without_allocating(config_factory) -> None:
    cfg = config_factory()
    cfg.backbone = BackboneConfig(preset="qwen3vl-2b-random", dtype="bfloat16", resize_to=256)
    cfg.decoder = DecoderConfig(width=768, depth=8, num_heads=12)
    with torch.device("meta"):
        policy = make_policy(cfg)
    backbone = policy.perception.backbone
    assert all(p.is_meta and p.dtype == torch.bfloat16 for p in policy.parameters())
    assert backbone.config.text_config.hidden_size == 2048
    assert policy.perception.manip_queries.shape == (8, 2048)
    assert len(policy.perception.prompt.tokenizer) == 151657  # Qwen's full vocabulary
    n_backbone = sum(p.numel() for p in backbone.parameters())
    assert 2.0e9 < n_backbone < 2.25e9
    assert policy.perception.preprocess.tokens_per_image(128, 128) == 64


def test_linear_patch_embedding_equals_the_conv3d_it_replaces() -> None:
    """Qwen3-VL's stride = kernel Conv3d patch embedding computed as a matrix product: the same
    outputs and gradients (float tolerance), the same parameter names."""
    from transformers import Qwen3VLConfig
    from transformers.models.qwen3_vl.modeling_qwen3_vl import Qwen3VLVisionPatchEmbed

    from mopa_rl.models.backbone import LinearPatchEmbed

    vision = Qwen3VLConfig().vision_config
    vision.hidden_size = 32
    torch.manual_seed(0)
    conv = Qwen3VLVisionPatchEmbed(vision)
    fast = Qwen3VLVisionPatchEmbed(vision)
    fast.load_state_dict(conv.state_dict())
    fast.__class__ = LinearPatchEmbed
    assert list(fast.state_dict()) == list(conv.state_dict())  # checkpoints load unchanged
    x = torch.randn(40, 3 * 2 * 16 * 16, generator=torch.Generator().manual_seed(1))
    a, b = conv(x), fast(x)
    torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)
    a.square().sum().backward()
    b.square().sum().backward()
    torch.testing.assert_close(fast.proj.weight.grad, conv.proj.weight.grad, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(fast.proj.bias.grad, conv.proj.bias.grad, rtol=1e-4, atol=1e-4)


def test_built_policies_use_the_linear_patch_embedding() -> None:
    from mopa_rl.models import PolicyConfig, make_policy
    from mopa_rl.models.backbone import LinearPatchEmbed

    torch.manual_seed(0)
    policy = make_policy(PolicyConfig(image_size=[64, 64]))
    assert isinstance(policy.perception.backbone.visual.patch_embed, LinearPatchEmbed)


def test_a_still_frame_given_once_embeds_as_the_repeated_one() -> None:
    """``repeat_frames=False`` rows are the repeated rows' first temporal slice, and the linear
    patch embedding (kernel folded over t) gives them the same embedding."""
    from transformers import Qwen3VLConfig
    from transformers.models.qwen3_vl.modeling_qwen3_vl import Qwen3VLVisionPatchEmbed

    from mopa_rl.models.backbone import LinearPatchEmbed
    from mopa_rl.models.preprocessing import ImagePreprocessor

    g = torch.Generator().manual_seed(3)
    images = torch.randint(0, 256, (3, 3, 64, 64), dtype=torch.uint8, generator=g)
    pre = ImagePreprocessor()
    full, grid = pre(images)
    once, grid_once = pre(images, repeat_frames=False)
    assert torch.equal(grid, grid_once) and once.shape == (full.shape[0], 3 * 16 * 16)
    assert torch.equal(once, full.view(-1, 3, 2, 256)[:, :, 0].reshape(-1, 768))
    vision = Qwen3VLConfig().vision_config
    vision.hidden_size = 32
    torch.manual_seed(0)
    embed = Qwen3VLVisionPatchEmbed(vision)
    reference = embed(full)  # transformers' own Conv3d on the repeated frames
    embed.__class__ = LinearPatchEmbed
    torch.testing.assert_close(embed(once), reference, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(embed(full), reference, rtol=1e-5, atol=1e-5)


def test_cached_vision_rotary_reuses_angles_of_the_same_ids_only(policy) -> None:
    from mopa_rl.models.backbone import CachedVisionRotaryEmbedding

    rotary = policy.perception.backbone.visual.rotary_emb
    assert type(rotary) is CachedVisionRotaryEmbedding
    x = torch.zeros(3)
    ids = torch.tensor([[0, 0], [0, 1], [1, 0], [1, 1]])
    first = rotary(x, ids)
    assert rotary(x, ids)[0] is first[0]  # the same tensor object: served from the cache
    fresh = super(CachedVisionRotaryEmbedding, rotary).forward(x, ids)  # transformers' own
    assert all(torch.equal(a, b) for a, b in zip(first, fresh, strict=True))
    other = ids.flip(0)  # different ids (another object): computed, not served
    assert torch.equal(rotary(x, other)[0], fresh[0].flip(0))
    ids[0, 0] = 1  # modified in place: its version changes, so the angles are recomputed
    assert not torch.equal(rotary(x, ids)[0], first[0])
