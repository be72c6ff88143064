"""The noisy denoising chain of a flow policy and its exact log-likelihood (ReinFlow).

A flow policy samples a chunk by Euler steps ``x_{k+1} = x_k + dt u(x_k, tau_k)`` from Gaussian
noise ``x_0`` (:mod:`mopa_rl.models.euler`). The marginal density of the final chunk has no closed
form, so policy gradients cannot use it. ReinFlow (Zhang et al., 2025) injects Gaussian noise in
every step instead:

    x_0 ~ N(0, I),    x_{k+1} = x_k + dt u(x_k, tau_k) + sigma_k(x_k) eps_k,    eps_k ~ N(0, I),

which makes the whole chain ``(x_0, ..., x_K)`` a Markov chain of Gaussians with the exact density

    log p(chain) = log N(x_0; 0, I) + sum_k log N(x_{k+1}; x_k + dt u(x_k, tau_k), sigma_k^2).

PPO's ratio is the ratio of these chain densities (the chain is the "action"; the executed
actions are a function of its last element). Everything lives in the policy's normalized action
space; chunks are whole-body ``(B, H, A)`` (the embodiment's merge of both branches), the chain
``(B, K + 1, H, A)``.

:class:`ChainNoise` gives ``sigma_k``: a fixed std, or a small network on the normalized state,
the flow time and the current chunk (ReinFlow's learnable noise), bounded in
``[sigma_min, sigma_max]`` so that exploration never collapses nor swamps the flow.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torch import nn

from mopa_rl.models.flow_policy import NORM_STATE_KEY, FlowPolicy
from mopa_rl.models.mot import sinusoidal_embedding

__all__ = ["NOISE_MODES", "ChainNoise", "chain_log_prob", "gaussian_log_density", "sample_chain"]

NOISE_MODES = ("learned", "fixed")
_LOG_2PI = math.log(2 * math.pi)


class ChainNoise(nn.Module):
    """Per-step noise std ``sigma_k (B, H, A)`` of the chain.

    Args:
        state_dim: normalized state size ``d_s`` (read from the conditioning's ``"state"``).
        chunk_size: ``H``.
        action_dim: ``A``.
        mode: ``"fixed"`` (``sigma_init`` everywhere, no parameters) or ``"learned"`` (an MLP over
            ``[state, tau embedding, x_k flattened]``, initialised to output ``sigma_init``).
        sigma_init, sigma_min, sigma_max: in normalized action units (demo actions have unit
            std per dim with ``action_norm=meanstd``).
        width, depth: the MLP's size (``"learned"``).
    """

    def __init__(
        self,
        state_dim: int,
        chunk_size: int,
        action_dim: int,
        *,
        mode: str = "learned",
        sigma_init: float = 0.1,
        sigma_min: float = 0.02,
        sigma_max: float = 0.3,
        width: int = 128,
        depth: int = 2,
    ) -> None:
        super().__init__()
        if mode not in NOISE_MODES:
            raise ValueError(f"noise mode must be one of {list(NOISE_MODES)}, got {mode!r}")
        if not 0 < sigma_min <= sigma_init <= sigma_max:
            raise ValueError(
                "expected 0 < sigma_min <= sigma_init <= sigma_max, got "
                f"{sigma_min}, {sigma_init}, {sigma_max}"
            )
        self.mode = mode
        self.chunk_size, self.action_dim = chunk_size, action_dim
        self.sigma_init, self.sigma_min, self.sigma_max = sigma_init, sigma_min, sigma_max
        self.time_dim = 32
        self.net: nn.Sequential | None = None
        if mode == "learned" and sigma_init < sigma_max:
            layers: list[nn.Module] = []
            width_in = state_dim + self.time_dim + chunk_size * action_dim
            for _ in range(depth):
                layers += [nn.Linear(width_in, width), nn.SiLU()]
                width_in = width
            out = nn.Linear(width_in, chunk_size * action_dim)
            # Zero weights and a bias at sigma_init: training starts from the fixed-noise chain.
            nn.init.zeros_(out.weight)
            frac = (sigma_init - sigma_min) / (sigma_max - sigma_min)
            nn.init.constant_(out.bias, math.log(max(frac, 1e-6) / max(1 - frac, 1e-6)))
            layers.append(out)
            self.net = nn.Sequential(*layers)

    def forward(self, state: torch.Tensor, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """``sigma (B, H, A)`` at normalized state ``(B, d_s)``, chunk ``x (B, H, A)``, ``tau (B,)``."""
        if self.net is None:
            return torch.full_like(x, self.sigma_init)
        t = sinusoidal_embedding(tau, self.time_dim)
        z = self.net(torch.cat([state.float(), t, x.reshape(x.shape[0], -1)], dim=-1))
        span = self.sigma_max - self.sigma_min
        return self.sigma_min + span * torch.sigmoid(z).reshape_as(x)


def gaussian_log_density(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """``log N(x; mean, diag(std^2))`` summed over the last two dims: ``(..., H, A) -> (...)``."""
    z = (x - mean) / std
    return (-0.5 * z.square() - std.log() - 0.5 * _LOG_2PI).sum(dim=(-2, -1))


def _velocity(
    policy: FlowPolicy, cond: TensorDictBase, x: torch.Tensor, tau: torch.Tensor
) -> torch.Tensor:
    """The policy's joint field on whole-body chunks ``(B, H, A)`` at ``tau (B,)`` -> ``(B, H, A)``."""
    a_man, a_mob = policy.embodiment.split(x)
    u_man, u_mob = policy.velocity(cond, a_man, a_mob, tau)
    return policy.embodiment.merge(u_man, u_mob)


def sample_chain(
    policy: FlowPolicy,
    noise: ChainNoise,
    cond: TensorDictBase,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample a noisy chain and its log-density.

    Args:
        policy: the flow policy (``velocity``, ``cfg.num_inference_steps`` = ``K``).
        noise: the per-step std.
        cond: ``policy.encode(...)`` of batch ``[B]``.
        generator: draws ``x_0`` then ``eps_0 .. eps_{K-1}``, each ``(B, H, A)``, in that order.

    Returns:
        ``chain (B, K + 1, H, A)`` (normalized; ``chain[:, -1]`` is the chunk) and
        ``log_prob (B,)``.
    """
    b, h, a = cond.batch_size[0], policy.chunk_size, policy.embodiment.action_dim
    k_steps, dev = policy.cfg.num_inference_steps, policy.device
    state = cond.get(NORM_STATE_KEY)
    x = torch.randn(b, h, a, generator=generator, device=dev)
    log_prob = gaussian_log_density(x, torch.zeros_like(x), torch.ones_like(x))
    chain = [x]
    dt = 1.0 / k_steps
    for k in range(k_steps):
        tau = torch.full((b,), k / k_steps, device=dev)
        mean = x + dt * _velocity(policy, cond, x, tau)
        std = noise(state, x, tau)
        x = mean + std * torch.randn(b, h, a, generator=generator, device=dev)
        log_prob = log_prob + gaussian_log_density(x, mean, std)
        chain.append(x)
    return torch.stack(chain, dim=1), log_prob


def chain_log_prob(
    policy: FlowPolicy, noise: ChainNoise, cond: TensorDictBase, chain: torch.Tensor
) -> torch.Tensor:
    """``log p(chain) (B,)`` of given chains ``(B, K + 1, H, A)`` under the current weights.

    The ``K`` transitions are evaluated in one batched field call (the conditioning repeated
    ``K`` times): differentiable in the field's and the noise network's parameters.
    """
    b, k1 = chain.shape[:2]
    k_steps = policy.cfg.num_inference_steps
    if k1 != k_steps + 1 or chain.shape[2:] != (policy.chunk_size, policy.embodiment.action_dim):
        raise ValueError(
            f"chain: expected (B, {k_steps + 1}, {policy.chunk_size}, "
            f"{policy.embodiment.action_dim}) for K={k_steps} Euler steps, got {tuple(chain.shape)}"
        )
    dev = chain.device
    x_prev = chain[:, :-1].reshape(b * k_steps, *chain.shape[2:])  # (B K, H, A)
    x_next = chain[:, 1:].reshape_as(x_prev)
    tau = (torch.arange(k_steps, device=dev, dtype=torch.float32) / k_steps).repeat(b)
    rep = cond.unsqueeze(1).expand(b, k_steps).reshape(b * k_steps)
    mean = x_prev + (1.0 / k_steps) * _velocity(policy, rep, x_prev, tau)
    std = noise(rep.get(NORM_STATE_KEY), x_prev, tau)
    steps = gaussian_log_density(x_next, mean, std).reshape(b, k_steps)
    x0 = chain[:, 0]
    start = gaussian_log_density(x0, torch.zeros_like(x0), torch.ones_like(x0))
    return start + steps.sum(dim=1)
