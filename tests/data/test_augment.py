"""RandomShift: each image is a crop of its replicate-padded self, shifts are seeded and bounded."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from mopa_rl.data.augment import RandomShift
from mopa_rl.keys import image_key


def _batch(b: int = 6, h: int = 12, w: int = 10) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    imgs = {
        cam: torch.randint(0, 256, (b, 3, h, w), generator=g, dtype=torch.uint8)
        for cam in ("head", "hand")
    }
    return TensorDict({"observation": {"image": imgs, "state": torch.zeros(b, 4)}}, batch_size=[b])


def _offset(orig: torch.Tensor, shifted: torch.Tensor, pad: int) -> tuple[int, int] | None:
    """The (y, x) crop offset of the padded ``orig`` that equals ``shifted`` (independent search)."""
    padded = F.pad(orig[None].float(), (pad,) * 4, mode="replicate")[0].to(torch.uint8)
    h, w = orig.shape[-2:]
    for y in range(2 * pad + 1):
        for x in range(2 * pad + 1):
            if torch.equal(padded[:, y : y + h, x : x + w], shifted):
                return y, x
    return None


def test_every_image_is_a_bounded_shift_of_itself_drawn_per_sample_and_camera() -> None:
    pad = 3
    before = _batch()
    after = RandomShift(pad, torch.Generator().manual_seed(1))(before.clone())
    offsets = []
    for cam in ("head", "hand"):
        a, b = before[image_key(cam)], after[image_key(cam)]
        assert b.dtype == torch.uint8 and b.shape == a.shape
        for i in range(a.shape[0]):
            off = _offset(a[i], b[i], pad)
            assert off is not None, f"{cam}[{i}] is not a shift of the original within {pad} px"
            offsets.append(off)
    assert len(set(offsets)) > 1, "all samples got the same shift"
    assert torch.equal(after["observation", "state"], before["observation", "state"])


def test_shifts_are_reproducible_from_the_generator_state() -> None:
    gen = torch.Generator().manual_seed(5)
    aug = RandomShift(4, gen)
    state = gen.get_state()
    first = aug(_batch())
    gen.set_state(state)
    second = aug(_batch())
    assert all(torch.equal(first[image_key(c)], second[image_key(c)]) for c in ("head", "hand"))
    third = aug(_batch())
    assert not torch.equal(first[image_key("head")], third[image_key("head")])


def test_zero_pad_is_the_identity_and_negative_pad_is_refused() -> None:
    batch = _batch()
    out = RandomShift(0, torch.Generator())(batch.clone())
    assert torch.equal(out[image_key("head")], batch[image_key("head")])
    with pytest.raises(ValueError, match="image shift pad must be >= 0"):
        RandomShift(-1, torch.Generator())


def test_shift_equals_pad_and_crop_at_the_drawn_offsets() -> None:
    """The gather gives exactly the crop of the replicate-padded image at the offsets the
    generator draws (so runs from before the gather reproduce their training batches)."""
    pad, imgs = 4, _batch(b=8, h=16, w=20)[image_key("head")]
    out = RandomShift(pad, torch.Generator().manual_seed(9)).shift(imgs)
    offsets = torch.randint(0, 2 * pad + 1, (8, 2), generator=torch.Generator().manual_seed(9))
    padded = F.pad(imgs.float(), (pad,) * 4, mode="replicate").to(torch.uint8)
    want = torch.stack(
        [padded[i, :, y : y + 16, x : x + 20] for i, (y, x) in enumerate(offsets.tolist())]
    )
    assert torch.equal(out, want)
