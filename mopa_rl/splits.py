"""Episode-seed splits: the one place that says which seeds make demonstrations and which evaluate.

An episode seed (``env.reset(seed=s)``) fully determines a MiniHAB episode, so keeping held-out
evaluation honest only needs disjoint seed ranges. Seeds are ints in ``[0, 2**31)``:

===========  ==================================  =============================================
split        seeds                               used by
===========  ==================================  =============================================
``demo``     ``[0, 1_000_000_000)``              ``scripts/make_demos.py`` (``seed=S``: S, S+1...)
``eval``     ``[1_000_000_000, 1_100_000_000)``  evaluation: run ``r`` uses block ``r`` below
``online``   ``[1_100_000_000, 2**31)``          DAgger / online rollouts (never evaluated on)
===========  ==================================  =============================================

Evaluation run ``r`` (the paper's protocol: 3 runs x 100 episodes per skill) uses the seeds
``EVAL_START + r * EVAL_BLOCK + i`` for ``i < episodes``, the same for every skill (each MiniHAB
skill mixes its own id into the episode RNG, so equal seeds give unrelated episodes across skills).
This module imports nothing heavy: data and training code use it without a simulator.
"""

from __future__ import annotations

__all__ = [
    "DEMO_SEEDS",
    "EVAL_BLOCK",
    "EVAL_SEEDS",
    "ONLINE_SEEDS",
    "SEED_LIMIT",
    "SPLITS",
    "demo_seeds",
    "eval_seeds",
    "online_seeds",
    "split_of",
]

SEED_LIMIT = 2**31
DEMO_SEEDS = range(0, 1_000_000_000)
EVAL_SEEDS = range(1_000_000_000, 1_100_000_000)
ONLINE_SEEDS = range(1_100_000_000, SEED_LIMIT)
#: Seeds per evaluation run (so runs never share a seed however many episodes each has).
EVAL_BLOCK = 100_000
SPLITS: dict[str, range] = {"demo": DEMO_SEEDS, "eval": EVAL_SEEDS, "online": ONLINE_SEEDS}


def _take(split: str, start: int, count: int) -> list[int]:
    seeds = SPLITS[split]
    if count < 0:
        raise ValueError(f"{split} seeds: count must be >= 0, got {count}")
    if start not in seeds or (count and start + count - 1 not in seeds):
        raise ValueError(
            f"{split} seeds must lie in [{seeds.start}, {seeds.stop}); "
            f"got start={start}, count={count} (last seed {start + count - 1})"
        )
    return list(range(start, start + count))


def demo_seeds(start: int, count: int) -> list[int]:
    """``count`` consecutive demonstration seeds from ``start`` (an offset into the demo range)."""
    return _take("demo", DEMO_SEEDS.start + start, count)


def eval_seeds(run: int, episodes: int) -> list[int]:
    """The held-out seeds of evaluation run ``run`` (0, 1, 2, ...)."""
    if not 0 <= run < len(EVAL_SEEDS) // EVAL_BLOCK:
        raise ValueError(f"eval run must lie in [0, {len(EVAL_SEEDS) // EVAL_BLOCK}), got {run}")
    if episodes > EVAL_BLOCK:
        raise ValueError(f"an eval run has at most {EVAL_BLOCK} episodes, got {episodes}")
    return _take("eval", EVAL_SEEDS.start + run * EVAL_BLOCK, episodes)


def online_seeds(start: int, count: int) -> list[int]:
    """``count`` consecutive seeds for online rollouts (DAgger), ``start`` an offset into the range."""
    return _take("online", ONLINE_SEEDS.start + start, count)


def split_of(seed: int) -> str:
    """Which split ``seed`` belongs to (``"demo"``, ``"eval"`` or ``"online"``)."""
    for name, seeds in SPLITS.items():
        if seed in seeds:
            return name
    raise ValueError(f"episode seeds lie in [0, 2**31), got {seed}")
