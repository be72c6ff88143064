"""Dual Perceptual Streams: the 4D mask and M-RoPE positions, verified by perturbation."""

from __future__ import annotations

import pytest
import torch

from mopa_rl.models import make_policy
from mopa_rl.models.queries import perception_attention_mask, query_position_ids

INSTR = ["pick the apple from the table", "open"]  # different lengths: the second is padded


def _images(batch: int = 2, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [
        torch.randint(0, 256, (batch, 3, 64, 64), dtype=torch.uint8, generator=g) for _ in range(2)
    ]


def test_mask_structure() -> None:
    valid = torch.tensor([[True, True, True], [True, True, False]])
    mask = perception_attention_mask(valid, (2, 2), torch.float32)
    assert mask.shape == (2, 1, 7, 7)
    blocked = torch.finfo(torch.float32).min
    assert set(mask.unique().tolist()) == {0.0, blocked}  # finfo.min, never -inf
    ok = mask[:, 0] == 0
    p, manip, mob = slice(0, 3), slice(3, 5), slice(5, 7)
    assert torch.equal(ok[0, p, p], torch.tril(torch.ones(3, 3, dtype=torch.bool)))  # causal P
    assert not ok[:, p, 3:].any()  # P never sees a bank
    assert ok[0, manip, p].all() and ok[0, mob, p].all()  # banks read all valid P
    assert not ok[1, 3:, 2].any()  # ... but not padding
    assert ok[:, manip, manip].all() and ok[:, mob, mob].all()  # full attention in a bank
    assert not ok[:, manip, mob].any() and not ok[:, mob, manip].any()  # banks isolated


def test_query_positions_follow_the_prefix() -> None:
    prefix = torch.tensor([[[0, 1, 2, 2, 5], [0, 1, 2, 0, 0]]]).expand(3, -1, -1)
    valid = torch.tensor([[True] * 5, [True, True, True, False, False]])
    pos = query_position_ids(prefix, valid, 3)
    assert pos.shape == (3, 2, 8)
    assert pos[:, 0, 5:].tolist() == [[6, 7, 8]] * 3
    assert pos[:, 1, 5:].tolist() == [[3, 4, 5]] * 3


@pytest.mark.parametrize(("changed", "fixed"), [("mobile", "manip"), ("manip", "mobile")])
def test_changing_one_bank_leaves_prefix_and_other_bank_bit_identical(
    policy, changed, fixed
) -> None:
    perception = policy.perception.eval()
    images = _images()
    with torch.no_grad():
        before = perception(images, INSTR)
        getattr(perception, f"{changed}_queries").add_(1.0)
        after = perception(images, INSTR)
    assert torch.equal(before.prefix, after.prefix)
    assert torch.equal(getattr(before, fixed), getattr(after, fixed))
    assert not torch.allclose(getattr(before, changed), getattr(after, changed))


def test_prefix_states_equal_the_models_own_forward(policy) -> None:
    """Our mask + explicit positions reproduce Qwen3-VL's native causal/padded/M-RoPE pass."""
    perception = policy.perception.eval()
    images = _images()
    stacked = torch.stack(images, 1).flatten(0, 1)
    pixels, grid = perception.preprocess(stacked)
    ids, valid, cached_pos = perception._prefix(INSTR, (1, 4, 4), 2, torch.device("cpu"))
    batch_pos, _ = perception.backbone.get_rope_index(
        ids,
        mm_token_type_ids=(ids == perception.prompt.ids.image_pad).int(),
        image_grid_thw=grid,
        attention_mask=valid.long(),
    )
    assert torch.equal(cached_pos, batch_pos)  # per-instruction cache == the batched call
    with torch.no_grad():
        native = perception.backbone(
            input_ids=ids,
            attention_mask=valid.long(),
            pixel_values=pixels,
            image_grid_thw=grid,
            mm_token_type_ids=(ids == perception.prompt.ids.image_pad).int(),
            use_cache=False,
        ).last_hidden_state
        ours = perception(images, INSTR)
    torch.testing.assert_close(ours.prefix[valid], native[valid], rtol=1e-5, atol=1e-5)


def test_padding_does_not_change_a_sample(policy) -> None:
    perception = policy.perception.eval()
    images = _images()
    with torch.no_grad():
        batched = perception(images, INSTR)
        alone = perception([im[1:] for im in images], INSTR[1:])
    torch.testing.assert_close(batched.manip[1:], alone.manip, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(batched.mobile[1:], alone.mobile, rtol=1e-5, atol=1e-5)


def test_both_cameras_of_every_sample_in_one_vision_call(policy) -> None:
    calls = []
    policy.perception.backbone.visual.register_forward_hook(
        lambda mod, args, out: calls.append(args[0].shape[0])
    )
    with torch.no_grad():
        policy.perception(_images(batch=3), ["a", "b", "c"])
    assert calls == [3 * 2 * 16]  # one call, 3 samples x 2 cameras x 16 patches


def test_shared_and_direct_variants_outputs(config_factory) -> None:
    torch.manual_seed(0)
    shared = make_policy(config_factory(variant="shared_query", queries_per_bank=4))
    with torch.no_grad():
        out = shared.perception(_images(), INSTR)
    assert out.manip.shape == (2, 8, 64) and out.manip is out.mobile and out.pad_mask is None
    direct = make_policy(config_factory(variant="direct_vlm"))
    with torch.no_grad():
        out = direct.perception(_images(), INSTR)
    assert out.manip.shape == out.prefix.shape and torch.equal(out.pad_mask, ~out.prefix_valid)
    assert out.pad_mask[1].any() and not out.pad_mask[0].any()


def test_eager_attention_gives_the_same_states(config_factory) -> None:
    """The float mask also drives transformers' eager attention (a bool mask would not)."""
    outs = {}
    for impl in ("sdpa", "eager"):
        torch.manual_seed(0)
        cfg = config_factory()
        cfg.backbone.attn_implementation = impl
        with torch.no_grad():
            outs[impl] = make_policy(cfg).perception.eval()(_images(), INSTR)
    torch.testing.assert_close(outs["eager"].manip, outs["sdpa"].manip, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(outs["eager"].mobile, outs["sdpa"].mobile, rtol=1e-5, atol=1e-5)


def test_prompt_layout_is_computed_once_per_instruction(policy, monkeypatch) -> None:
    perception = policy.perception
    calls = []
    original = perception.backbone.get_rope_index
    monkeypatch.setattr(
        perception.backbone, "get_rope_index", lambda *a, **k: calls.append(1) or original(*a, **k)
    )
    with torch.no_grad():
        perception(_images(batch=3), ["pick", "open", "pick"])
        perception(_images(batch=3, seed=1), ["open", "pick", "pick"])
    assert len(calls) == 2  # two distinct instructions, six samples, two steps


def test_precomputed_vision_inputs_change_nothing_and_are_built_once(policy, monkeypatch) -> None:
    """The grid-only tensors handed to the vision tower give bit-identical states and gradients
    to the tower building them itself, and are built once per image count and grid."""
    perception = policy.perception

    def run() -> tuple[torch.Tensor, list[torch.Tensor]]:
        policy.zero_grad(set_to_none=True)
        out = perception(_images(batch=3), ["pick", "open", "pick"])
        (out.manip.square().sum() + out.mobile.sum()).backward()
        grads = [p.grad.clone() for p in perception.backbone.visual.parameters()]
        return out.manip.detach(), grads

    cached_states, cached_grads = run()
    import mopa_rl.models.queries as queries

    built = []
    original = queries.get_vision_position_ids
    monkeypatch.setattr(
        queries, "get_vision_position_ids", lambda *a, **k: built.append(1) or original(*a, **k)
    )
    run()
    assert built == []  # the same batch shape: served from the cache
    monkeypatch.setattr(perception, "_precomputed_vision_inputs", lambda *a, **k: {})
    own_states, own_grads = run()  # the tower computes them itself
    assert torch.equal(cached_states, own_states)
    assert all(torch.equal(a, b) for a, b in zip(cached_grads, own_grads, strict=True))
    # ...and the tower does read them: perturbed rotary positions change the states.
    good = queries.DualPerceptualStreams._precomputed_vision_inputs

    def perturbed(self, *args):
        inputs = dict(good(self, *args))
        inputs["image_position_ids"] = inputs["image_position_ids"].flip(0)
        return inputs

    monkeypatch.setattr(perception, "_precomputed_vision_inputs", perturbed.__get__(perception))
    assert not torch.equal(run()[0], own_states)


def test_prefix_rows_are_each_samples_own_layout_right_padded(policy) -> None:
    perception = policy.perception
    instr = ["open", "pick the apple from the table", "open", "place it", "open"]
    ids, valid, pos = perception._prefix(instr, (1, 4, 4), 2, torch.device("cpu"))
    assert ids.shape[1] == max(len(perception._layout(s, (1, 4, 4), 2)[0]) for s in instr)
    for i, s in enumerate(instr):  # independent of the grouping: one sample at a time
        row_ids, row_pos = perception._layout(s, (1, 4, 4), 2)
        n = len(row_ids)
        assert torch.equal(ids[i, :n], row_ids) and torch.equal(pos[:, i, :n], row_pos)
        assert valid[i, :n].all() and not valid[i, n:].any()
        assert (ids[i, n:] == perception.prompt.ids.pad).all() and (pos[:, i, n:] == 0).all()


def test_vision_inputs_made_under_inference_mode_do_not_reach_a_training_step(policy) -> None:
    """An evaluation under inference_mode between training steps (eval.every) must leave the
    cached tensors usable by autograd, and the cached rotary angles work in both modes."""
    perception = policy.perception
    with torch.inference_mode():
        first = perception(_images(batch=3), ["pick", "open", "pick"]).manip
        again = perception(_images(batch=3), ["pick", "open", "pick"]).manip
    assert torch.equal(first, again)
    out = perception(_images(batch=3), ["pick", "open", "pick"])
    out.manip.sum().backward()  # raised "Inference tensors cannot be saved for backward" before
    assert torch.equal(out.manip.detach(), first)
