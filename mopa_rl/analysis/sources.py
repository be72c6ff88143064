"""What the analyses read: a trained policy, and observation frames from a demo dataset or the sim.

A frame batch is a TensorDict ``(F,)`` with exactly what :meth:`MoPAPolicy.encode` reads:
``("observation", "image", <cam>)`` uint8 ``(F, 3, H, W)`` for each of the policy's cameras,
``("observation", "state")`` ``(F, d_s)`` and ``"language_instruction"`` (``F`` strings); each
source also says where every frame comes from (episode and step, or sim seed and step).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from tensordict import NonTensorStack, TensorDict, TensorDictBase

from mopa_rl.checkpoints import load_trained_policy, resolve
from mopa_rl.keys import INSTRUCTION_KEY, STATE_KEY, image_key

if TYPE_CHECKING:  # the model stack (transformers) loads only when a policy is
    from mopa_rl.models import MoPAPolicy

__all__ = [
    "Frames",
    "demo_batches",
    "load_policy",
    "open_demos",
    "pick_rows",
    "sim_frames",
]


@dataclass
class Frames:
    """Observations to analyse.

    Attributes:
        td: TensorDict ``(F,)`` (see the module docstring for its keys).
        info: one dict per frame saying where it comes from.
    """

    td: TensorDictBase
    info: list[dict[str, Any]] = field(default_factory=list)


def load_policy(
    checkpoint: str | None, *, ema: bool = True, device: str = "cpu"
) -> tuple[MoPAPolicy, Path]:
    """The policy of a training run, a training checkpoint or a policy directory, in eval mode.

    Args:
        checkpoint: a run directory (its ``checkpoints/last``), a checkpoint directory, or a
            directory written by :meth:`MoPAPolicy.save`.
        ema: use the checkpoint's EMA weights when it has them (as ``scripts/evaluate.py`` does).

    Returns:
        ``(policy, checkpoint directory)``.
    """
    ckpt = resolve(checkpoint)  # raises naming checkpoint=...
    return load_trained_policy(ckpt, ema=ema, device=device), ckpt


# -- demo datasets ------------------------------------------------------------------------------
def open_demos(data_dir: str | None, cameras: Sequence[str], cache_dir: str | None = None) -> Any:
    """The demo buffer over ``data_dir`` (converted once and cached, as training does).

    Returns:
        a :class:`~mopa_rl.data.DemoReplayBuffer`; ``buffer[rows]`` gives frame batches.
    """
    from mopa_rl.data import make_demo_buffer

    if not data_dir:
        raise ValueError("data_dir=... is required: a folder of .h5 demo files (make_demos.py)")
    if not Path(data_dir).is_dir():
        raise FileNotFoundError(f"data_dir={data_dir!r} is not a directory")
    return make_demo_buffer(
        [data_dir], cache_dir=cache_dir, cameras=list(cameras), batch_size=1, progress=False
    )


def pick_rows(
    n_rows: int, *, fraction: float | None = None, count: int | None = None, seed: int = 0
) -> torch.Tensor:
    """A seeded random subset of ``n_rows`` frames, sorted: ``ceil(fraction * n)`` or ``count``.

    Returns:
        int64 ``(k,)`` storage rows.
    """
    if fraction is not None and not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction={fraction} must lie in (0, 1]")
    if count is not None and count < 1:
        raise ValueError(f"frames={count} must be >= 1")
    k = math.ceil(fraction * n_rows) if fraction is not None else min(count or n_rows, n_rows)
    g = torch.Generator().manual_seed(seed)
    return torch.randperm(n_rows, generator=g)[:k].sort().values


def demo_batches(
    buffer: Any, rows: torch.Tensor, batch_size: int
) -> Iterator[tuple[TensorDictBase, list[dict[str, Any]]]]:
    """``(frames (b,), where each frame comes from)`` for ``rows`` in batches of ``batch_size``."""
    if batch_size < 1:
        raise ValueError(f"batch_size={batch_size} must be >= 1")
    for chunk in rows.split(batch_size):
        td = buffer[chunk]
        yield td, [dict(t, row=int(r)) for t, r in zip(buffer.trace(td), chunk, strict=True)]


# -- the simulator ------------------------------------------------------------------------------
def sim_frames(policy: MoPAPolicy, skill: str, *, steps: int, frames: int, seed: int) -> Frames:
    """Run ``policy`` in MiniHAB ``skill`` for up to ``steps`` steps (chunk execution, as in
    evaluation) and keep ``frames`` observations evenly spaced over the rollout.

    The episode is the ``seed``-th held-out evaluation episode (:func:`mopa_rl.splits.eval_seeds`),
    so it is never one the policy was trained on.
    """
    from torchrl.envs import InitTracker, TransformedEnv
    from torchrl.envs.utils import step_mdp

    from mopa_rl.envs import make_env
    from mopa_rl.models import make_chunk_executor
    from mopa_rl.splits import eval_seeds

    if steps < 1 or frames < 1:
        raise ValueError(f"steps={steps} and frames={frames} must be >= 1")
    episode_seed = eval_seeds(0, seed + 1)[seed]
    env = make_env(
        skill,
        obs_mode="rgb",
        max_episode_steps=steps,
        cameras=list(policy.cameras),
        image_size=tuple(policy.cfg.image_size),
    )
    tenv = TransformedEnv(env, InitTracker())
    act = make_chunk_executor(policy)
    picks = set(torch.linspace(0, steps - 1, frames).round().long().tolist())
    kept: list[TensorDictBase] = []
    info: list[dict[str, Any]] = []
    try:
        policy.set_seed(episode_seed)
        td = tenv.reset(seed=episode_seed)
        with torch.no_grad():
            for t in range(steps):
                if t in picks:
                    kept.append(_observation(td, policy.cameras))
                    info.append({"skill": skill, "episode_seed": episode_seed, "step": t})
                td = tenv.step(act(td))
                if bool(td["next", "done"].any()):
                    break
                td = step_mdp(td)
    finally:
        tenv.close()
    return Frames(_stack(kept), info)


def _observation(td: TensorDictBase, cameras: Sequence[str]) -> dict[str, Any]:
    """One env step's inputs of the policy (batch of one env)."""
    return {
        "images": {c: td.get(image_key(c))[0].clone() for c in cameras},
        "state": td.get(STATE_KEY)[0].clone(),
        "instruction": str(td[INSTRUCTION_KEY]),
    }


def _stack(observations: list[dict[str, Any]]) -> TensorDict:
    cams = list(observations[0]["images"])
    data = {
        "observation": {
            "image": {c: torch.stack([o["images"][c] for o in observations]) for c in cams},
            "state": torch.stack([o["state"] for o in observations]),
        },
        INSTRUCTION_KEY: NonTensorStack(*[o["instruction"] for o in observations]),
    }
    return TensorDict(data, batch_size=[len(observations)])
