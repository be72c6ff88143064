"""Synchronous Euler integration of the coupled flow (paper Eq. 9).

Convention (the paper's): ``tau = 0`` is noise, ``tau = 1`` is data. Both chunks start from
independent Gaussian noise and take ``N`` steps of size ``1/N`` at ``tau_n = n / N``; both
velocities are evaluated on the same pre-update pair before either chunk moves.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

__all__ = ["VelocityFn", "euler_sample"]

#: ``(A_tau^man, A_tau^mob, tau (B,)) -> (U^man, U^mob)``.
VelocityFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def euler_sample(
    velocity: VelocityFn, noise_man: torch.Tensor, noise_mob: torch.Tensor, num_steps: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Integrate from ``tau = 0`` to ``tau = 1``.

    Args:
        velocity: the joint vector field (conditioning already bound).
        noise_man, noise_mob: starting chunks ``(B, H, d_man)``, ``(B, H, d_mob)``.
        num_steps: ``N``.

    Returns:
        the chunks at ``tau = 1``, same shapes as the noise.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    a_man, a_mob = noise_man, noise_mob
    dt = 1.0 / num_steps
    for n in range(num_steps):
        tau = torch.full((a_man.shape[0],), n / num_steps, device=a_man.device)
        u_man, u_mob = velocity(a_man, a_mob, tau)  # both from the same pre-update pair
        a_man, a_mob = a_man + dt * u_man, a_mob + dt * u_mob
    return a_man, a_mob
