"""Coupled conditional flow matching (paper Eq. 8) as a TorchRL ``LossModule``.

Convention (paper's; openpi/LeRobot pi0 use the opposite): ``tau = 0`` is noise, ``tau = 1`` is
data. Per sample, one ``tau`` shared by both branches; independent noise ``A_0^k ~ N(0, I)``;
``A_tau^k = (1 - tau) A_0^k + tau A_1^k``; target ``U^k = A_1^k - A_0^k``. The clean chunks are
the demonstration chunk in the policy's normalized action space, split by the embodiment.

``loss_k = lambda_k * sum(valid squared errors of branch k) / (d_k * number of valid steps)``:
with no padding this is the batch mean of ``lambda_k / (H d_k) ||U_hat^k - U^k||_F^2``; steps
flagged by ``action_is_pad`` are left out of both sums. ``loss = loss_man + loss_mob`` (a trainer
that sums every ``loss_*`` entry gets the same value).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_IS_PAD_KEY

if TYPE_CHECKING:
    from mopa_rl.models import FlowPolicy

__all__ = ["CoupledFlowMatchingLoss"]

_TAU_SAMPLING = ("uniform", "beta")


class CoupledFlowMatchingLoss(LossModule):
    """Branch-normalized flow-matching loss for a :class:`~mopa_rl.models.FlowPolicy` (MoPA or a baseline).

    Args:
        policy: the policy (``encode``, ``velocity``, ``action_normalizer``, ``embodiment``).

    Keyword Args:
        lambda_man, lambda_mob: branch weights ``lambda_k``.
        tau_sampling: ``"uniform"`` (the paper's ``tau ~ U(0, 1)``) or ``"beta"``:
            ``tau = 1 - s``, ``s ~ Beta(beta_alpha, beta_beta)``; with the defaults (1.5, 1) that is
            openpi's time density written in the paper's convention (more weight near noise).
        generator: optional ``torch.Generator`` for tau and noise. Draw order: tau ``(B,)``, then
            ``A_0^man (B, H, d_man)``, then ``A_0^mob (B, H, d_mob)``.

    The policy is held as a plain submodule (``functional`` is False): its parameters are the
    loss's parameters, which keeps FSDP/DDP wrapping and optimizers simple.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            action_chunk: demonstration chunk ``(B, H, A)`` in raw units.
            action_is_pad: ``(B, H)`` bool, True at padded steps (optional in the input).
        """

        action_chunk: NestedKey = ACTION_CHUNK_KEY
        action_is_pad: NestedKey = ACTION_IS_PAD_KEY

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        policy: FlowPolicy,
        *,
        lambda_man: float = 1.0,
        lambda_mob: float = 1.0,
        tau_sampling: str = "uniform",
        beta_alpha: float = 1.5,
        beta_beta: float = 1.0,
        generator: torch.Generator | None = None,
    ) -> None:
        if tau_sampling not in _TAU_SAMPLING:
            raise ValueError(f"tau_sampling must be one of {_TAU_SAMPLING}, got {tau_sampling!r}")
        super().__init__()
        self.policy = policy
        self.lambda_man = float(lambda_man)
        self.lambda_mob = float(lambda_mob)
        self.tau_sampling = tau_sampling
        self.beta_alpha, self.beta_beta = float(beta_alpha), float(beta_beta)
        self.generator = generator

    @property
    def functional(self) -> bool:
        return False

    @property
    def in_keys(self) -> list[NestedKey]:
        return [*self.policy.in_keys, self.tensor_keys.action_chunk, self.tensor_keys.action_is_pad]

    @property
    def out_keys(self) -> list[NestedKey]:
        return ["loss_man", "loss_mob", "loss"]

    def sample_tau(self, batch: int, device: torch.device) -> torch.Tensor:
        """Flow times ``(B,)`` in [0, 1]."""
        if self.tau_sampling == "uniform":
            return torch.rand(batch, generator=self.generator, device=device)
        # torch's Beta sampler takes no generator: with one, draw a seed from it and sample
        # under a forked global RNG, so results still depend on the generator alone.
        gen = self.generator
        seed = (
            None
            if gen is None
            else int(torch.randint(2**62, (1,), generator=gen, device=gen.device))
        )
        cuda = [device] if device.type == "cuda" else []
        with torch.random.fork_rng(devices=cuda, enabled=seed is not None):
            if seed is not None:
                torch.manual_seed(seed)
            conc = torch.tensor([self.beta_alpha, self.beta_beta], device=device)
            s = torch.distributions.Beta(conc[0], conc[1]).sample((batch,))
        return 1.0 - s

    def _targets(
        self, tensordict: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        policy = self.policy
        chunk = tensordict.get(self.tensor_keys.action_chunk, None)
        want = (policy.chunk_size, policy.embodiment.action_dim)
        if chunk is None or chunk.ndim != 3 or tuple(chunk.shape[1:]) != want:
            got = None if chunk is None else tuple(chunk.shape)
            raise ValueError(
                f"{self.tensor_keys.action_chunk}: expected (B, {want[0]}, {want[1]}), got {got}"
            )
        b, h = chunk.shape[:2]
        pad = tensordict.get(self.tensor_keys.action_is_pad, None)
        if pad is None:
            pad = torch.zeros(b, h, dtype=torch.bool, device=chunk.device)
        elif tuple(pad.shape) != (b, h):
            raise ValueError(
                f"{self.tensor_keys.action_is_pad}: expected (B, H) = {(b, h)}, got {tuple(pad.shape)}"
            )
        a1 = policy.action_normalizer(chunk.to(policy.device, torch.float32))
        a1_man, a1_mob = policy.embodiment.split(a1)
        return a1_man, a1_mob, pad.to(policy.device, torch.bool)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Returns a TensorDict with scalar ``loss_man``, ``loss_mob`` and ``loss``."""
        a1_man, a1_mob, pad = self._targets(tensordict)
        cond = self.policy.encode(tensordict)
        b, dev = a1_man.shape[0], a1_man.device
        tau = self.sample_tau(b, dev)
        a0_man = torch.randn(a1_man.shape, generator=self.generator, device=dev)
        a0_mob = torch.randn(a1_mob.shape, generator=self.generator, device=dev)
        t = tau[:, None, None]
        u_man, u_mob = self.policy.velocity(
            cond, (1 - t) * a0_man + t * a1_man, (1 - t) * a0_mob + t * a1_mob, tau
        )
        valid = (~pad).to(torch.float32)  # (B, H)
        n_valid = valid.sum().clamp_min(1.0)
        loss_man = self._branch_loss(u_man, a1_man - a0_man, valid, n_valid) * self.lambda_man
        loss_mob = self._branch_loss(u_mob, a1_mob - a0_mob, valid, n_valid) * self.lambda_mob
        return TensorDict(
            {"loss_man": loss_man, "loss_mob": loss_mob, "loss": loss_man + loss_mob},
            batch_size=[],
        )

    @staticmethod
    def _branch_loss(
        pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, n_valid: torch.Tensor
    ) -> torch.Tensor:
        """``sum over valid (b, h) of ||pred - target||^2 / (d_k * n_valid)``."""
        sq = (pred - target).pow(2).sum(-1)  # (B, H)
        # max(d_k, 1): an empty branch (a fixed-base arm has no mobility, d_mob = 0) adds 0, not NaN
        return (sq * valid).sum() / (n_valid * max(pred.shape[-1], 1))
