"""Query attention maps: the recorded probabilities are the model's softmax, and they land on the
right image tokens."""

from __future__ import annotations

import math
from functools import partial

import pytest
import torch

from mopa_rl.analysis.attention import (
    AttentionRecorder,
    query_attention_maps,
    resolve_layers,
    token_layout,
)
from mopa_rl.analysis.reports import branch_labels
from mopa_rl.models.queries import perception_attention_mask
from mopa_rl.models.vision_attention import PACKED_VISION_ATTENTION

N_TOK = 16  # 128 px, patch 16, merge 2: 4 x 4 merged tokens per camera


def _rotate_half(x: torch.Tensor) -> torch.Tensor:
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat([-x2, x1], dim=-1)


def _independent_probs(attn, hidden, cos, sin, mask) -> torch.Tensor:
    """Softmax attention from the layer's q/k projections, written out here: ``(B, nh, T, T)``."""
    b, t, _ = hidden.shape
    hd = attn.head_dim
    q = attn.q_norm(attn.q_proj(hidden).view(b, t, -1, hd)).transpose(1, 2)
    k = attn.k_norm(attn.k_proj(hidden).view(b, t, -1, hd)).transpose(1, 2)
    cos, sin = cos[:, None], sin[:, None]
    q, k = q * cos + _rotate_half(q) * sin, k * cos + _rotate_half(k) * sin
    k = k.repeat_interleave(q.shape[1] // k.shape[1], dim=1)  # grouped KV heads
    scores = q @ k.transpose(-1, -2) / math.sqrt(hd) + mask
    return scores.float().softmax(dim=-1)


def _valid(policy, instructions) -> torch.Tensor:
    lengths = [len(policy.perception.prompt.prompt_ids(s, [N_TOK, N_TOK])) for s in instructions]
    valid = torch.zeros(len(lengths), max(lengths), dtype=torch.bool)
    for i, n in enumerate(lengths):
        valid[i, :n] = True
    return valid


def test_recorded_probabilities_equal_an_independent_softmax(policy_factory, batch_factory) -> None:
    policy = policy_factory()
    td = batch_factory(3)  # three instruction lengths: P is right-padded
    layers = policy.perception.backbone.language_model.layers
    inputs: dict[int, tuple] = {}

    def capture(i, module, args, kwargs):
        inputs[i] = (
            kwargs["hidden_states"],
            kwargs["position_embeddings"],
            kwargs["attention_mask"],
        )

    handles = [
        layer.self_attn.register_forward_pre_hook(partial(capture, i), with_kwargs=True)
        for i, layer in enumerate(layers)
    ]
    try:
        with torch.no_grad(), AttentionRecorder(policy.perception.backbone) as rec:
            policy.encode(td)
            probs = rec.pop()
            refs = {
                i: _independent_probs(layers[i].self_attn, h, *pe, m)
                for i, (h, pe, m) in inputs.items()
            }
    finally:
        for h in handles:
            h.remove()
    assert sorted(probs) == [0, 1]
    valid = _valid(policy, list(td["language_instruction"]))
    designed = perception_attention_mask(valid, policy.perception.bank_sizes, torch.float32)
    q = policy.cfg.queries_per_bank
    for i, p in probs.items():
        assert p.shape == (3, 4, valid.shape[1] + 2 * q, valid.shape[1] + 2 * q)
        torch.testing.assert_close(p, refs[i], atol=1e-6, rtol=1e-5)
        mask = inputs[i][2]
        assert torch.equal(mask, designed)  # the model ran with the Dual Perceptual Streams mask
        blocked = (mask == torch.finfo(mask.dtype).min).expand_as(p)
        assert (p[blocked] == 0).all(), "a masked key got attention"
        torch.testing.assert_close(p.sum(-1), torch.ones(p.shape[:-1]))
        t_p = valid.shape[1]
        manip, mobile = slice(t_p, t_p + q), slice(t_p + q, t_p + 2 * q)
        assert (p[:, :, manip, mobile] == 0).all() and (p[:, :, mobile, manip] == 0).all()


def test_recorder_changes_nothing_and_cleans_up(policy_factory, batch_factory) -> None:
    policy = policy_factory()
    backbone = policy.perception.backbone
    td = batch_factory(2)
    with torch.no_grad():
        plain = policy.encode(td)
        with AttentionRecorder(backbone, layers=[-1], mean_heads=True) as rec:
            recorded = policy.encode(td)
            assert backbone.config.text_config._attn_implementation == "eager"
            assert backbone.config.vision_config._attn_implementation == PACKED_VISION_ATTENTION
        assert list(rec.pop()) == [1] and rec.layers == [1]
    for key in ("manip_query_states", "mobile_query_states"):
        torch.testing.assert_close(recorded[key], plain[key], atol=1e-5, rtol=1e-5)
    assert backbone.config.text_config._attn_implementation == "sdpa"
    assert backbone.config.vision_config._attn_implementation == PACKED_VISION_ATTENTION
    assert all(not layer.self_attn._forward_hooks for layer in backbone.language_model.layers)


def test_token_layout_matches_the_prompt_and_the_patch_order(policy_factory) -> None:
    policy = policy_factory()
    perception = policy.perception
    text = "pick up the apple"
    ids = perception._layout(text, (1, 8, 8), 2)[0]  # the ids the model itself reads
    lay = token_layout(policy, text, prefix_len=len(ids))
    pads = (ids == perception.prompt.ids.image_pad).nonzero().flatten()
    assert torch.equal(torch.cat(lay.image), pads) and [len(c) for c in lay.image] == [16, 16]
    assert lay.grid == (4, 4)
    assert torch.equal(lay.banks["manip"], torch.arange(len(ids), len(ids) + 8))
    assert torch.equal(lay.banks["mobile"], torch.arange(len(ids) + 8, len(ids) + 16))
    # The preprocessor keeps each 2 x 2 patch group contiguous and the vision merger fuses each
    # group into one token, so a bright 32 x 32 block at grid cell (r, c) is token r * 4 + c.
    pre = perception.preprocess
    for r, c in ((0, 0), (1, 3), (3, 2)):
        img = torch.zeros(1, 3, 128, 128, dtype=torch.uint8)
        img[..., 32 * r : 32 * (r + 1), 32 * c : 32 * (c + 1)] = 255
        rows = (pre(img)[0] > 0).any(-1).nonzero().flatten()
        assert set((rows // 4).tolist()) == {r * 4 + c}


def test_maps_are_the_banks_attention_on_each_camera(policy_factory, batch_factory) -> None:
    policy = policy_factory()
    td = batch_factory(3)
    maps = query_attention_maps(policy, td, layers=[0], batch_size=2)  # two batches
    assert maps.maps.shape == (3, 2, 2, 4, 4) and maps.banks == {
        "mobile": "mobile",
        "manip": "manip",
    }
    assert (maps.maps >= 0).all() and torch.isfinite(maps.maps).all()
    torch.testing.assert_close(maps.image_mass, maps.maps.sum((-1, -2)))
    assert (maps.image_mass > 0).all() and (maps.image_mass.sum(-1) <= 1 + 1e-6).all()
    # The same numbers by hand from the recorded layer-0 probabilities (mean over the 4 heads).
    with torch.no_grad(), AttentionRecorder(policy.perception.backbone, layers=[0]) as rec:
        policy.encode(td)
        probs = rec.pop()[0].mean(1)  # (B, T, T)
    t_p = probs.shape[-1] - 16
    for i, text in enumerate(td["language_instruction"]):
        ids = torch.tensor(policy.perception.prompt.prompt_ids(text, [N_TOK, N_TOK]))
        cams = (ids == policy.perception.prompt.ids.image_pad).nonzero().flatten().chunk(2)
        for b, rows in ((0, slice(t_p + 8, t_p + 16)), (1, slice(t_p, t_p + 8))):  # mobile, manip
            for c, cols in enumerate(cams):
                want = probs[i, rows][:, cols].mean(0).reshape(4, 4)
                torch.testing.assert_close(maps.maps[i, b, c], want)


@pytest.mark.parametrize(("variant", "bank"), [("shared_query", "shared"), ("direct_vlm", "text")])
def test_single_source_variants_show_it_in_both_panels(
    policy_factory, batch_factory, variant, bank
) -> None:
    policy = policy_factory(variant)
    maps = query_attention_maps(policy, batch_factory(2))
    assert maps.banks == {"mobile": bank, "manip": bank}
    assert torch.equal(maps.maps[:, 0], maps.maps[:, 1])
    labels = branch_labels(maps.banks)
    assert labels[0] != labels[1] and all(("Shared" in s) or ("text" in s) for s in labels)


def test_layers_are_checked() -> None:
    assert resolve_layers(None, 3) == [0, 1, 2] and resolve_layers([-1, 0], 3) == [0, 2]
    with pytest.raises(ValueError, match=r"layers=\[5\]"):
        resolve_layers([5], 3)
    with pytest.raises(ValueError, match="layers"):
        resolve_layers([], 3)
