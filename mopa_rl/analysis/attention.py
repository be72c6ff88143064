"""Query attention over the camera images, read from the backbone's own attention probabilities.

The perception runs the Qwen3-VL text decoder once over ``Z = [P, Q^Manip, Q^Mob]`` under a
custom 4D mask (:mod:`mopa_rl.models.queries`). :class:`AttentionRecorder` switches that decoder to
transformers' eager attention for the duration of a forward pass (sdpa computes the same softmax
but never returns it; the vision tower keeps its implementation) and records, with a forward
hook on each ``Qwen3VLTextAttention``, the probabilities that layer multiplied its values by. So
the maps are the model's real attention, not a re-computation: masked keys hold exactly 0 and
every row sums to 1 over its unmasked keys (tested, as is equality with a softmax computed
independently from the q/k projections). Eager attention takes its softmax in float32 and casts
it to the backbone's dtype, so a bf16 backbone gives bf16-rounded probabilities.

:func:`query_attention_maps` then averages the probabilities **over all heads** (the mean of the
query heads; grouped KV heads are shared, so nothing else to weigh) and **over the selected text
layers** (default: all of them, ``layers=None``; ``layers=[-1]`` is the last), takes each bank's
rows (the mean over its query tokens) and their columns at each camera's ``<|image_pad|>`` tokens,
and reshapes those to the camera's merged token grid ``(H / (p m), W / (p m))`` (``H, W`` after
``backbone.resize_to``; patch ``p`` and
spatial merge ``m`` of the vision tower; merged tokens are row-major, see
:class:`~mopa_rl.models.preprocessing.ImagePreprocessor`).

What the banks are per variant: ``mopa`` and the action-head ablations (``no_joint_attention``,
``no_corresponding_access``, ``queries_*``) have the Manip and the Mobile bank; ``shared_query``
has one bank of ``2q`` tokens that both branches read (both panels show it); ``direct_vlm`` has no
bank, both branches read P itself, so both panels show P's text tokens after the last image
(the instruction and the chat suffix), the only P rows that see every camera.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase

from mopa_rl.keys import INSTRUCTION_KEY
from mopa_rl.models import MoPAPolicy
from mopa_rl.models.vision_attention import set_text_attn_implementation

__all__ = [
    "BRANCHES",
    "AttentionMaps",
    "AttentionRecorder",
    "TokenLayout",
    "instruction_list",
    "query_attention_maps",
    "token_layout",
]

#: Panel order of the paper's figure (Mobile | RGB | Manip): axis 1 of the maps.
BRANCHES = ("mobile", "manip")
_BANK_NAMES = {"manip_queries": "manip", "mobile_queries": "mobile", "shared_queries": "shared"}


class AttentionRecorder:
    """Record the text decoder's attention probabilities during forward passes.

    Usage::

        with AttentionRecorder(policy.perception.backbone, layers=None) as rec:
            policy.encode(frames)
        probs = rec.pop()  # {layer: (B, n_heads, T, T)} or (B, T, T) with mean_heads=True

    Args:
        backbone: the policy's ``Qwen3VLModel``.
        layers: text layers to record (negative: from the end); ``None``: all.
        mean_heads: store the mean over heads ``(B, T, T)`` instead of ``(B, n_heads, T, T)``.
    """

    def __init__(
        self, backbone: Any, layers: Sequence[int] | None = None, mean_heads: bool = False
    ) -> None:
        self.backbone = backbone
        self.decoder_layers = backbone.language_model.layers
        self.layers = resolve_layers(layers, len(self.decoder_layers))
        self.mean_heads = mean_heads
        self._weights: dict[int, list[torch.Tensor]] = {i: [] for i in self.layers}
        self._handles: list[Any] = []
        self._previous: str | None = None

    def __enter__(self) -> AttentionRecorder:
        text_config = self.backbone.config.text_config
        self._previous = text_config._attn_implementation
        set_text_attn_implementation(self.backbone, "eager")
        for i in self.layers:
            attn = self.decoder_layers[i].self_attn
            self._handles.append(attn.register_forward_hook(self._hook(i)))
        return self

    def __exit__(self, *exc: object) -> None:
        for h in self._handles:
            h.remove()
        self._handles.clear()
        set_text_attn_implementation(self.backbone, self._previous)

    def _hook(self, layer: int) -> Any:
        def hook(module: Any, args: Any, output: tuple[torch.Tensor, torch.Tensor | None]) -> None:
            weights = output[1]
            if weights is None:  # would mean eager was not in effect: never silently skip
                raise RuntimeError(f"text layer {layer} returned no attention weights")
            weights = weights.detach().float()
            self._weights[layer].append(weights.mean(1) if self.mean_heads else weights)

        return hook

    def pop(self) -> dict[int, torch.Tensor]:
        """The probabilities recorded since the last ``pop``, per layer, batches concatenated."""
        out = {i: torch.cat(w) for i, w in self._weights.items() if w}
        if len(out) != len(self.layers):
            raise RuntimeError("no forward pass was recorded (call the policy inside the `with`)")
        self._weights = {i: [] for i in self.layers}
        return out


def resolve_layers(layers: Sequence[int] | None, n_layers: int) -> list[int]:
    """Layer indices in ``[0, n_layers)`` from ``layers`` (``None``: all; negatives from the end)."""
    if layers is None:
        return list(range(n_layers))
    if not layers:
        raise ValueError("layers=[] selects no layer (use null for all)")
    bad = [i for i in layers if not -n_layers <= i < n_layers]
    if bad:
        raise ValueError(
            f"layers={list(layers)}: {bad} out of range for {n_layers} text layers "
            f"(valid: {-n_layers}..{n_layers - 1})"
        )
    return sorted({i % n_layers for i in layers})


@dataclass(frozen=True)
class TokenLayout:
    """Positions in ``Z`` of one sample.

    Attributes:
        image: per camera, the positions of its merged patch tokens ``(n_tok,)``, row-major.
        grid: merged token grid of every image ``(rows, cols)``, ``rows * cols = n_tok``.
        banks: bank name -> its row positions (``manip``/``mobile``, ``shared`` or ``text``).
        branches: branch (``mobile``/``manip``) -> the bank its action stream reads.
    """

    image: tuple[torch.Tensor, ...]
    grid: tuple[int, int]
    banks: dict[str, torch.Tensor]
    branches: dict[str, str]


def token_layout(policy: MoPAPolicy, instruction: str, prefix_len: int) -> TokenLayout:
    """Where the image tokens and the query rows of a sample sit in ``Z``.

    Args:
        instruction: the sample's instruction (its prompt ids give the image positions).
        prefix_len: ``T_p``, the batch's padded prefix length (the banks start there).
    """
    perception = policy.perception
    pre = perception.preprocess
    h, w = pre.output_size(*policy.cfg.image_size)
    side = pre.patch_size * pre.merge_size
    grid = (h // side, w // side)
    n_cam = len(policy.cameras)
    ids = torch.tensor(
        perception.prompt.prompt_ids(instruction, [grid[0] * grid[1]] * n_cam)
    )  # (T_i,)
    pads = (ids == perception.prompt.ids.image_pad).nonzero().flatten()
    image = tuple(pads.chunk(n_cam))  # cameras appear in prompt order, one block each
    sizes, names = perception.bank_sizes, perception.bank_names
    if not sizes:  # direct_vlm: P's rows after the last image read every camera
        last_image = int((ids == perception.prompt.ids.vision_end).nonzero().max())
        text = torch.arange(last_image + 1, len(ids))
        return TokenLayout(image, grid, {"text": text}, {b: "text" for b in BRANCHES})
    starts = torch.tensor((0, *sizes)).cumsum(0)[:-1] + prefix_len  # Z = [P, bank_0, bank_1]
    banks = {
        _BANK_NAMES[n]: torch.arange(s, s + size)
        for n, s, size in zip(names, starts.tolist(), sizes, strict=True)
    }
    branches = {b: b if b in banks else "shared" for b in BRANCHES}
    return TokenLayout(image, grid, banks, branches)


@dataclass
class AttentionMaps:
    """Attention of each branch's query bank over each camera's patch tokens.

    Attributes:
        maps: ``(F, 2, C, rows, cols)`` mean attention probability per merged patch token, branch
            axis in :data:`BRANCHES` order (mobile, manip), cameras in the policy's order.
        image_mass: ``(F, 2, C)`` attention mass on each camera's tokens (the sum of the map).
        banks: branch -> bank read (``manip``/``mobile``, ``shared``, ``text``).
        layers: text layers averaged; heads are always averaged (all of them).
        cameras: camera names.
    """

    maps: torch.Tensor
    image_mass: torch.Tensor
    banks: dict[str, str]
    layers: list[int]
    cameras: tuple[str, ...]


def query_attention_maps(
    policy: MoPAPolicy,
    frames: TensorDictBase,
    *,
    layers: Sequence[int] | None = None,
    batch_size: int = 8,
) -> AttentionMaps:
    """Run the policy's perception on ``frames`` (``(F,)``, see :mod:`.sources`) and map each
    query bank's attention back to the camera token grids (see the module docstring)."""
    rec = AttentionRecorder(policy.perception.backbone, layers, mean_heads=True)
    maps, mass, banks = [], [], {}
    with torch.no_grad(), rec:
        for start in range(0, frames.batch_size[0], batch_size):
            batch = frames[start : start + batch_size]
            policy.encode(batch)
            probs = torch.stack(list(rec.pop().values())).mean(0)  # (B, T, T): layers, heads
            m, s, banks = _maps_of_batch(policy, batch, probs)
            maps.append(m)
            mass.append(s)
    return AttentionMaps(torch.cat(maps), torch.cat(mass), banks, rec.layers, policy.cameras)


def _maps_of_batch(
    policy: MoPAPolicy, batch: TensorDictBase, probs: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, dict[str, str]]:
    """``(B, 2, C, rows, cols)`` maps and ``(B, 2, C)`` masses from ``probs (B, T, T)``."""
    instructions = instruction_list(batch)
    prefix_len = probs.shape[-1] - sum(policy.perception.bank_sizes)
    maps, mass = [], []
    for i, text in enumerate(instructions):
        lay = token_layout(policy, text, prefix_len)
        per_branch = []
        for branch in BRANCHES:
            rows = probs[i, lay.banks[lay.branches[branch]]]  # (n_rows, T)
            per_branch.append(torch.stack([rows[:, cols].mean(0) for cols in lay.image]))
        m = torch.stack(per_branch)  # (2, C, n_tok)
        maps.append(m.reshape(*m.shape[:2], *lay.grid))
        mass.append(m.sum(-1))
    return torch.stack(maps), torch.stack(mass), {b: lay.branches[b] for b in BRANCHES}


def instruction_list(batch: TensorDictBase) -> list[str]:
    """The ``B`` instructions of a frame batch (one string per frame, or one for all)."""
    value = batch.get(INSTRUCTION_KEY)
    items = value.tolist() if hasattr(value, "tolist") else value
    return [items] * batch.batch_size[0] if isinstance(items, str) else [str(s) for s in items]
