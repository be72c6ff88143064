"""The server side of batched inference: one policy copy acting on batches of requests.

:class:`NoiseConditionedPolicy` wraps a :class:`~mopa_rl.models.FlowPolicy` for TorchRL's
:class:`~torchrl.modules.inference_server.InferenceServer`: each request row brings its own
starting noise (:mod:`.noise`), so a row's chunk does not depend on which other rows share its
batch. What batching does change is float rounding: the CPU kernels of a batch of B rows do not
add in the same order as those of one row (seen: differences up to about 4e-7 in actions of
order 1). A batch of one reproduces the policy's own call bit for bit.
"""

from __future__ import annotations

from functools import partial

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_KEY
from mopa_rl.models.euler import euler_sample

from .noise import NOISE_MAN_KEY, NOISE_MOB_KEY

__all__ = ["NoiseConditionedPolicy"]


class NoiseConditionedPolicy(TensorDictModuleBase):
    """A FlowPolicy that integrates from the noise each request carries.

    Reads the policy's ``in_keys`` plus :data:`NOISE_MAN_KEY` ``(B, H, d_man)`` and
    :data:`NOISE_MOB_KEY` ``(B, H, d_mob)`` (unscaled; the policy's ``noise_scale`` is applied
    here); returns a new TensorDict ``[B]`` with ``("vla_action", "chunk")`` ``(B, H, A)`` and
    ``"action"`` ``(B, A)`` in raw action units, on the policy's device.
    """

    def __init__(self, policy: torch.nn.Module) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys = [*policy.in_keys, NOISE_MAN_KEY, NOISE_MOB_KEY]
        self.out_keys = [ACTION_CHUNK_KEY, ACTION_KEY]

    @torch.no_grad()  # grad mode is per thread: the server's thread has its own
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims != 1:
            raise ValueError(f"expected requests stacked to [B], got {tensordict.batch_size}")
        b = tensordict.batch_size[0]
        chunk = self._chunk(tensordict, *self._noise(tensordict))
        return TensorDict(
            {ACTION_CHUNK_KEY: chunk, ACTION_KEY: chunk[:, 0]}, batch_size=[b], device=chunk.device
        )

    def _noise(self, td: TensorDictBase) -> list[torch.Tensor]:
        """The rows' noise ``(B, H, d_man)``, ``(B, H, d_mob)``, checked, scaled, on the device."""
        policy, b = self.policy, td.batch_size[0]
        out = []
        for key, width in ((NOISE_MAN_KEY, policy.embodiment.d_man),
                           (NOISE_MOB_KEY, policy.embodiment.d_mob)):  # fmt: skip
            x = td.get(key, None)
            want = (b, policy.chunk_size, width)
            if x is None or tuple(x.shape) != want or not x.is_floating_point():
                got = None if x is None else f"{x.dtype} {tuple(x.shape)}"
                raise ValueError(f"{key}: expected float noise of shape {want}, got {got}")
            out.append(x.to(policy.device, torch.float32) * policy.noise_scale)
        return out

    def _chunk(self, td: TensorDictBase, man: torch.Tensor, mob: torch.Tensor) -> torch.Tensor:
        """``FlowPolicy.sample_chunk`` from the given noise: ``(b, H, A)``."""
        policy = self.policy
        cond = policy.encode(td)
        velocity = partial(policy.velocity, cond)
        a_man, a_mob = euler_sample(velocity, man, mob, policy.cfg.num_inference_steps)
        return policy.action_normalizer.unnormalize(policy.embodiment.merge(a_man, a_mob))
