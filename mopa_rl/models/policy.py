"""The MoPA policy as a TensorDict module.

Reads ``("observation", "image", <cam>)`` uint8 ``(B, 3, H, W)`` for every camera,
``("observation", "state")`` ``(B, d_s)`` and ``"language_instruction"`` (one string per sample);
writes ``("vla_action", "chunk")`` ``(B, H, A)`` and ``"action"`` (its first step) in raw action
units. It owns the state and action normalizers (buffers, saved with the weights); the flow lives
in normalized action space.

Why not ``torchrl.modules.vla.VLAWrapperBase``: it reads one primary and one wrist image key and
writes only the chunk; MoPA reads the embodiment's camera list and must also write ``"action"``.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from mopa_rl.embodiment import Embodiment
from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_KEY, INSTRUCTION_KEY, STATE_KEY, image_key
from mopa_rl.models.action_head import Perception2Action
from mopa_rl.models.config import PolicyConfig
from mopa_rl.models.queries import DualPerceptualStreams
from mopa_rl.models.sampler import euler_sample
from mopa_rl.normalization import Normalizer, NormStats

__all__ = ["MoPAPolicy"]

MANIP_STATES_KEY = "manip_query_states"
MOBILE_STATES_KEY = "mobile_query_states"
QUERY_PAD_KEY = "query_pad_mask"
NORM_STATE_KEY = "state"


class MoPAPolicy(TensorDictModuleBase):
    """Dual Perceptual Streams + Perception2Action + coupled flow sampling.

    Build it with :func:`mopa_rl.models.make_policy`; reload with :meth:`load`.

    Args:
        cfg: the policy config.
        perception: backbone + query banks.
        action_head: the joint action head ``G_psi``.
        embodiment: action split and cameras.
        norm_stats: ``{"state": NormStats, "action": NormStats}`` (identity when ``None``).
    """

    def __init__(
        self,
        cfg: PolicyConfig,
        perception: DualPerceptualStreams,
        action_head: Perception2Action,
        embodiment: Embodiment,
        norm_stats: Mapping[str, NormStats] | None = None,
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.embodiment = embodiment
        self.cameras = tuple(cfg.cameras or embodiment.cameras)
        if not self.cameras:
            raise ValueError(
                f"embodiment {embodiment.name!r} lists no cameras and cfg.cameras is unset"
            )
        self.perception = perception
        self.action_head = action_head
        stats = _check_stats(norm_stats, cfg.state_dim, embodiment.action_dim)
        self.state_normalizer = Normalizer(stats["state"], cfg.state_norm, cfg.state_norm_min_scale)
        self.action_normalizer = Normalizer(
            stats["action"], cfg.action_norm, cfg.action_norm_min_scale
        )
        self.in_keys = [image_key(c) for c in self.cameras] + [STATE_KEY, INSTRUCTION_KEY]
        self.out_keys = [ACTION_CHUNK_KEY, ACTION_KEY]
        self.generator: torch.Generator | None = None

    # -- sizes --------------------------------------------------------------------------------
    @property
    def chunk_size(self) -> int:
        return self.cfg.chunk_size

    @property
    def device(self) -> torch.device:
        return self.action_normalizer.shift.device

    def set_seed(self, seed: int) -> None:
        """Draw the sampler's noise from a generator seeded with ``seed`` (reproducible chunks)."""
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    # -- inputs -------------------------------------------------------------------------------
    def _images(self, td: TensorDictBase) -> list[torch.Tensor]:
        h, w = self.cfg.image_size
        out = []
        for cam in self.cameras:
            key = image_key(cam)
            img = td.get(key, None)
            if img is None:
                present = list(td.get(key[:-1]).keys()) if key[:-1] in td.keys(True) else []
                raise KeyError(
                    f"missing camera image {key}: the policy reads cameras {list(self.cameras)}, "
                    f"the tensordict has images for {present}"
                )
            if img.dtype != torch.uint8 or img.ndim != 4 or tuple(img.shape[1:]) != (3, h, w):
                raise ValueError(
                    f"{key}: expected uint8 (B, 3, {h}, {w}), got {img.dtype} {tuple(img.shape)}"
                )
            out.append(img)
        return out

    def _state(self, td: TensorDictBase) -> torch.Tensor:
        state = td.get(STATE_KEY, None)
        if state is None:
            raise KeyError(f"missing {STATE_KEY}: expected (B, {self.cfg.state_dim}) float")
        if state.ndim != 2 or state.shape[-1] != self.cfg.state_dim:
            raise ValueError(
                f"{STATE_KEY}: expected (B, {self.cfg.state_dim}), got {tuple(state.shape)}"
            )
        return state.to(self.device, torch.float32)

    def _instructions(self, td: TensorDictBase, batch: int) -> list[str]:
        value = td.get(INSTRUCTION_KEY, None)
        if value is None:
            raise KeyError(f"missing {INSTRUCTION_KEY!r}: one string per sample expected")
        items = value.tolist() if hasattr(value, "tolist") else value
        items = [items] * batch if isinstance(items, str) else list(items)
        if len(items) != batch or not all(isinstance(s, str) for s in items):
            raise ValueError(
                f"{INSTRUCTION_KEY!r}: expected {batch} strings, got {type(value).__name__} {items!r}"
            )
        return items

    # -- model --------------------------------------------------------------------------------
    def encode(self, tensordict: TensorDictBase) -> TensorDict:
        """Backbone + query banks, once per observation.

        Returns:
            TensorDict ``[B]`` with ``"manip_query_states"`` and ``"mobile_query_states"``
            ``(B, q, D)``, the normalized ``"state"`` ``(B, d_s)`` and, for ``direct_vlm``,
            ``"query_pad_mask"`` ``(B, q)`` (True = padding).
        """
        if tensordict.batch_dims != 1:
            raise ValueError(
                f"expected a tensordict with batch dims [B], got {tensordict.batch_size}"
            )
        images = self._images(tensordict)
        state = self._state(tensordict)
        b = state.shape[0]
        out = self.perception(images, self._instructions(tensordict, b))
        fields = {
            MANIP_STATES_KEY: out.manip,
            MOBILE_STATES_KEY: out.mobile,
            NORM_STATE_KEY: self.state_normalizer(state),
        }
        if out.pad_mask is not None:
            fields[QUERY_PAD_KEY] = out.pad_mask
        return TensorDict(fields, batch_size=[b], device=self.device)

    def velocity(
        self, cond: TensorDictBase, a_man: torch.Tensor, a_mob: torch.Tensor, tau: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint vector field on normalized chunks ``(B, H, d_man)``, ``(B, H, d_mob)`` at ``tau (B,)``."""
        return self.action_head(
            cond.get(MANIP_STATES_KEY),
            cond.get(MOBILE_STATES_KEY),
            cond.get(NORM_STATE_KEY),
            a_man,
            a_mob,
            tau,
            cond.get(QUERY_PAD_KEY, None),
        )

    def sample_noise(
        self, batch: int, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Independent standard-normal starting chunks ``(B, H, d_man)``, ``(B, H, d_mob)``."""
        gen = generator if generator is not None else self.generator
        h, dev = self.chunk_size, self.device
        if gen is not None and gen.device != dev:
            raise ValueError(
                f"noise generator is on {gen.device} but the policy is on {dev} "
                "(call set_seed after moving the policy, or pass a generator on its device)"
            )
        man = torch.randn(batch, h, self.embodiment.d_man, generator=gen, device=dev)
        mob = torch.randn(batch, h, self.embodiment.d_mob, generator=gen, device=dev)
        return man, mob

    def sample_chunk(
        self, tensordict: TensorDictBase, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Whole-body chunk ``(B, H, A)`` in raw action units; one backbone pass, N decoder passes."""
        cond = self.encode(tensordict)
        noise = self.sample_noise(cond.batch_size[0], generator)
        velocity = partial(self.velocity, cond)
        a_man, a_mob = euler_sample(velocity, *noise, self.cfg.num_inference_steps)
        return self.action_normalizer.unnormalize(self.embodiment.merge(a_man, a_mob))

    def forward(
        self, tensordict: TensorDictBase, generator: torch.Generator | None = None
    ) -> TensorDictBase:
        """Write ``("vla_action", "chunk")`` ``(B, H, A)`` and ``"action"`` ``(B, A)``.

        An unbatched tensordict (batch ``[]``) is treated as a batch of one.
        """
        work = tensordict.unsqueeze(0) if tensordict.batch_dims == 0 else tensordict
        chunk = self.sample_chunk(work, generator)
        if tensordict.batch_dims == 0:
            chunk = chunk.squeeze(0)
        tensordict.set(ACTION_CHUNK_KEY, chunk)
        tensordict.set(ACTION_KEY, chunk[..., 0, :])
        return tensordict

    # -- persistence --------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write weights (safetensors), config (json) and tokenizer files to directory ``path``."""
        from mopa_rl.models.checkpoint import save_policy

        save_policy(self, path)

    @classmethod
    def load(cls, path: str | Path, device: torch.device | str | None = None) -> MoPAPolicy:
        """Rebuild a policy saved with :meth:`save` (no network, no pretrained directory)."""
        from mopa_rl.models.checkpoint import load_policy

        return load_policy(path, device)


def _check_stats(
    stats: Mapping[str, NormStats] | None, state_dim: int, action_dim: int
) -> dict[str, NormStats]:
    stats = dict(stats or {})
    want = {"state": state_dim, "action": action_dim}
    for name, dim in want.items():
        if name not in stats:  # explicit CPU tensors: stays valid under a meta/cuda device context
            ones = torch.ones(dim, device="cpu")
            stats[name] = NormStats(torch.zeros(dim, device="cpu"), ones, -ones, ones)
        if stats[name].dim != dim:
            raise ValueError(f"norm_stats[{name!r}] has dim {stats[name].dim}, expected {dim}")
    return stats
