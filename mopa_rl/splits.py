"""Episode-seed splits: the one place that says which seeds make demonstrations, which choose
recipes and which report results.

An episode seed (``env.reset(seed=s)``) fully determines a MiniHAB episode, so keeping held-out
evaluation honest only needs disjoint seed ranges. Seeds are ints in ``[0, 2**31)``:

==========  ==================================  ==============================================
split       seeds                               used by
==========  ==================================  ==============================================
``demo``    ``[0, 900_000_000)``                ``scripts/make_demos.py`` (``seed=S``: S, S+1...)
``test``    ``[900_000_000, 1_000_000_000)``    reported rows only (``evaluate.py split=test``)
``val``     ``[1_000_000_000, 1_100_000_000)``  every recipe, iteration and checkpoint choice
``online``  ``[1_100_000_000, 2**31)``          DAgger / online rollouts (never evaluated on)
==========  ==================================  ==============================================

``val`` is the range that was called ``eval`` until 2026-12-25: every recipe up to then was tuned
on it, so it became the validation split and ``test`` is a range no run had touched (demos only
ever used the first few thousand demo seeds; online rollouts draw from ``online``). Choose on
``val``; touch ``test`` once per recipe, for the row you report.

Evaluation run ``r`` of a split (the paper's protocol: 3 runs x 100 episodes per skill) uses the
seeds ``start + r * EVAL_BLOCK + i`` for ``i < episodes``, the same for every skill (each MiniHAB
skill mixes its own id into the episode RNG, so equal seeds give unrelated episodes across skills).
This module imports nothing heavy: data and training code use it without a simulator.
"""

from __future__ import annotations

__all__ = [
    "DEMO_SEEDS",
    "EVAL_BLOCK",
    "EVAL_SPLITS",
    "ONLINE_SEEDS",
    "SEED_LIMIT",
    "SPLITS",
    "TEST_SEEDS",
    "VAL_SEEDS",
    "check_eval_split",
    "demo_seeds",
    "eval_seeds",
    "online_seeds",
    "split_of",
]

SEED_LIMIT = 2**31
DEMO_SEEDS = range(0, 900_000_000)
TEST_SEEDS = range(900_000_000, 1_000_000_000)
VAL_SEEDS = range(1_000_000_000, 1_100_000_000)
ONLINE_SEEDS = range(1_100_000_000, SEED_LIMIT)
#: Seeds per evaluation run (so runs never share a seed however many episodes each has).
EVAL_BLOCK = 100_000
#: Every split, in seed order.
SPLITS: dict[str, range] = {
    "demo": DEMO_SEEDS,
    "test": TEST_SEEDS,
    "val": VAL_SEEDS,
    "online": ONLINE_SEEDS,
}
#: The splits an evaluation may run on.
EVAL_SPLITS = ("val", "test")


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


def check_eval_split(split: str) -> str:
    """``split`` if evaluations may run on it (``"val"`` or ``"test"``), else a ValueError."""
    if split not in EVAL_SPLITS:
        raise ValueError(
            f"evaluation split must be one of {list(EVAL_SPLITS)} ('val' to choose recipes, "
            f"'test' for reported rows), got {split!r}"
        )
    return split


def demo_seeds(start: int, count: int) -> list[int]:
    """``count`` consecutive demonstration seeds from ``start`` (an offset into the demo range)."""
    return _take("demo", DEMO_SEEDS.start + start, count)


def eval_seeds(run: int, episodes: int, split: str = "val") -> list[int]:
    """The held-out seeds of evaluation run ``run`` (0, 1, 2, ...) of ``split`` (val | test)."""
    seeds = SPLITS[check_eval_split(split)]
    if not 0 <= run < len(seeds) // EVAL_BLOCK:
        raise ValueError(f"eval run must lie in [0, {len(seeds) // EVAL_BLOCK}), got {run}")
    if episodes > EVAL_BLOCK:
        raise ValueError(f"an eval run has at most {EVAL_BLOCK} episodes, got {episodes}")
    return _take(split, seeds.start + run * EVAL_BLOCK, episodes)


def online_seeds(start: int, count: int) -> list[int]:
    """``count`` consecutive seeds for online rollouts (DAgger), ``start`` an offset into the range."""
    return _take("online", ONLINE_SEEDS.start + start, count)


def split_of(seed: int) -> str:
    """Which split ``seed`` belongs to (``"demo"``, ``"test"``, ``"val"`` or ``"online"``)."""
    for name, seeds in SPLITS.items():
        if seed in seeds:
            return name
    raise ValueError(f"episode seeds lie in [0, 2**31), got {seed}")
