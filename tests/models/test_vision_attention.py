"""The batched vision attention computes what Qwen3-VL's per-image SDPA loop computes."""

from __future__ import annotations

import copy

import pytest
import torch

from mopa_rl.models.vision_attention import PACKED_VISION_ATTENTION, packed_sdpa_attention


def _per_image(q, k, v, lengths, scale):
    """Reference: one SDPA call per image, the loop in Qwen3VLVisionAttention."""
    outs = [
        torch.nn.functional.scaled_dot_product_attention(a, b, c, scale=scale)
        for a, b, c in zip(*(t.split(lengths, dim=2) for t in (q, k, v)), strict=True)
    ]
    return torch.cat(outs, dim=2).transpose(1, 2)  # (1, T, h, d)


@pytest.mark.parametrize("lengths", [[16, 16, 16, 16], [16, 4, 9]])
def test_packed_attention_equals_the_per_image_loop(lengths) -> None:
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(1, 2, sum(lengths), 8, generator=g) for _ in range(3))
    cu = torch.tensor([0, *torch.tensor(lengths).cumsum(0).tolist()], dtype=torch.int32)
    out, _ = packed_sdpa_attention(None, q, k, v, scaling=0.3, cu_seq_lens_q=cu, cu_seq_lens_k=cu)
    torch.testing.assert_close(out, _per_image(q, k, v, lengths, 0.3), atol=1e-6, rtol=1e-5)


def test_vision_tower_outputs_and_gradients_are_unchanged(policy, batch_factory) -> None:
    """The whole policy's loss and every gradient match the per-image SDPA path."""
    from mopa_rl.objectives import CoupledFlowMatchingLoss

    backbone = policy.perception.backbone
    with torch.no_grad():  # sharper attention than at init, so a wrong pattern shows
        for block in backbone.visual.blocks:
            block.attn.qkv.weight.mul_(8.0)
    assert backbone.config.vision_config._attn_implementation == PACKED_VISION_ATTENTION
    assert backbone.config.text_config._attn_implementation == "sdpa"
    reference = copy.deepcopy(policy)
    reference.perception.backbone.config.vision_config._attn_implementation = "sdpa"
    assert backbone.config.vision_config._attn_implementation == PACKED_VISION_ATTENTION

    batch = batch_factory(4, seed=3)
    grads = []
    for model in (policy, reference):
        loss = CoupledFlowMatchingLoss(model, generator=torch.Generator().manual_seed(1))
        value = loss(batch.clone())["loss"]
        value.backward()
        grads.append(
            (value.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None])
        )
    (a, ga), (b, gb) = grads
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    assert len(ga) == len(gb) > 0
    for x, y in zip(ga, gb, strict=True):
        torch.testing.assert_close(x, y, atol=1e-5, rtol=1e-4)


def test_bad_calls_are_refused() -> None:
    q = torch.zeros(1, 2, 4, 8)
    with pytest.raises(ValueError, match="needs cu_seq_lens_q"):
        packed_sdpa_attention(None, q, q, q)
    with pytest.raises(ValueError, match="not causal"):
        packed_sdpa_attention(None, q, q, q, is_causal=True, cu_seq_lens_q=torch.tensor([0, 4]))


def test_the_option_turns_it_off(config_factory) -> None:
    from mopa_rl.models import make_policy
    from mopa_rl.models.config import BackboneConfig

    policy = make_policy(config_factory(backbone=BackboneConfig(packed_vision_attention=False)))
    assert policy.perception.backbone.config.vision_config._attn_implementation == "sdpa"
