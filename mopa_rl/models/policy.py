"""The MoPA policy as a TensorDict module.

Reads ``("observation", "image", <cam>)`` uint8 ``(B, 3, H, W)`` for every camera,
``("observation", "state")`` ``(B, d_s)`` and ``"language_instruction"`` (one string per sample);
writes ``("vla_action", "chunk")`` ``(B, H, A)`` and ``"action"`` (its first step) in raw action
units. It owns the state and action normalizers (buffers, saved with the weights); the flow lives
in normalized action space.

Normalizers, sampling and persistence are :class:`~mopa_rl.models.flow_policy.FlowPolicy`'s.

Why not ``torchrl.modules.vla.VLAWrapperBase``: it reads one primary and one wrist image key and
writes only the chunk; MoPA reads the embodiment's camera list and must also write ``"action"``.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDict, TensorDictBase

from mopa_rl.embodiment import Embodiment
from mopa_rl.keys import INSTRUCTION_KEY, STATE_KEY, image_key
from mopa_rl.models.action_head import Perception2Action
from mopa_rl.models.config import PolicyConfig
from mopa_rl.models.flow_policy import NORM_STATE_KEY, FlowPolicy
from mopa_rl.models.queries import DualPerceptualStreams
from mopa_rl.normalization import NormStats

__all__ = ["MoPAPolicy"]

MANIP_STATES_KEY = "manip_query_states"
MOBILE_STATES_KEY = "mobile_query_states"
QUERY_PAD_KEY = "query_pad_mask"


class MoPAPolicy(FlowPolicy):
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
        super().__init__(cfg, embodiment, norm_stats)
        self.cameras = tuple(cfg.cameras or embodiment.cameras)
        if not self.cameras:
            raise ValueError(
                f"embodiment {embodiment.name!r} lists no cameras and cfg.cameras is unset"
            )
        self.perception = perception
        self.action_head = action_head
        self.in_keys = [image_key(c) for c in self.cameras] + [STATE_KEY, INSTRUCTION_KEY]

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
        self._check_batch(tensordict)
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
