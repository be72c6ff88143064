"""Noise-injected demonstrations (DART: Laskey et al., "DART: Noise Injection for Robust Imitation
Learning", CoRL 2017).

While the demonstrator acts, Gaussian noise is added to the action that is *executed*; the action
*recorded* as the label is the demonstrator's clean action for the state it is in. The demos then
cover states a little off the demonstrator's own route, each labelled with the way back, which is
what a learner needs once its own small errors take it there. Every MiniHAB demonstrator is a
feedback policy (its action is a function of the current state), so the clean label of a noisy
state is simply its action there.

Noise is drawn per action group of Fetch's whole-body action (arm 7, gripper 1, torso 1, base 2;
in the controller's normalized units, clipped to [-1, 1] after adding) from a generator seeded by
the episode seed, so a demo file is reproducible. A schedule picks which episodes (a fraction, by
seed) and which steps (a window) are noised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mopa_rl.embodiment import FETCH

__all__ = ["NOISE_GROUPS", "DemoNoise"]

#: Whole-body action indices of each noise group (Fetch's 11-D action).
NOISE_GROUPS: dict[str, tuple[int, ...]] = {
    "arm": tuple(range(7)),
    "gripper": (FETCH.action_names.index("gripper"),),
    "torso": (FETCH.action_names.index("torso_lift_joint"),),
    "base": (FETCH.action_names.index("base_forward"), FETCH.action_names.index("base_yaw")),
}
_SALT = 0xDA27  # separates the noise stream from every other use of the episode seed


@dataclass
class DemoNoise:  # not frozen: Hydra fills it from the command line
    """Standard deviations per action group and the schedule (see the module docstring).

    Attributes:
        arm, gripper, torso, base: noise std of each group (normalized action units).
        episodes: fraction of episodes that are noised (each decided by its seed).
        start, stop: steps ``start <= t < stop`` of a noised episode get noise (``stop`` None:
            to the end).
        keep_failed: keep noised episodes that end in failure (their labels are still the
            demonstrator's clean actions); otherwise only successful episodes are written.
    """

    arm: float = 0.0
    gripper: float = 0.0
    torso: float = 0.0
    base: float = 0.0
    episodes: float = 1.0
    start: int = 0
    stop: int | None = None
    keep_failed: bool = False

    def __post_init__(self) -> None:
        for name in NOISE_GROUPS:
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"noise.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.episodes <= 1.0:
            raise ValueError(f"noise.episodes must lie in [0, 1], got {self.episodes}")
        if self.start < 0 or (self.stop is not None and self.stop <= self.start):
            raise ValueError(
                f"noise steps need 0 <= start < stop, got start={self.start} stop={self.stop}"
            )

    @property
    def enabled(self) -> bool:
        return self.episodes > 0 and any(getattr(self, g) > 0 for g in NOISE_GROUPS)

    def sigma(self) -> np.ndarray:
        """Per-dimension std of the whole-body action ``(11,)``."""
        out = np.zeros(FETCH.action_dim, dtype=np.float64)
        for name, idx in NOISE_GROUPS.items():
            out[list(idx)] = getattr(self, name)
        return out

    def for_episode(self, seed: int) -> EpisodeNoise | None:
        """The noise of episode ``seed``, or ``None`` when the schedule leaves it clean."""
        if not self.enabled:
            return None
        rng = np.random.default_rng([int(seed), _SALT])
        if rng.uniform() >= self.episodes:
            return None
        return EpisodeNoise(rng, self.sigma(), self.start, self.stop)


class EpisodeNoise:
    """One episode's noise stream: ``perturb(t, action)`` -> the action to execute."""

    def __init__(self, rng: np.random.Generator, sigma: np.ndarray, start: int, stop: int | None):
        self.rng, self.sigma, self.start, self.stop = rng, sigma, start, stop

    def perturb(self, t: int, action: np.ndarray) -> np.ndarray:
        """``action (..., 11)`` plus this step's noise, clipped to [-1, 1] (step ``t`` from 0).

        A draw is taken every step (inside the window or not), so the noise of step ``t`` does
        not depend on the window.
        """
        eps = self.rng.normal(0.0, 1.0, size=self.sigma.shape) * self.sigma
        if t < self.start or (self.stop is not None and t >= self.stop):
            return action
        return np.clip(action + eps.astype(action.dtype), -1.0, 1.0)
