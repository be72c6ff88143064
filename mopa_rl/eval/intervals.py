"""Uncertainty of success rates: binomial intervals over episodes, spread over repetitions.

Why: a rate from 10 episodes has a 95% interval about 50 points wide, and a one-run table that
prints "40.0 +- 0.0" says the opposite. Every rate the reports print carries the Wilson score
interval over its episodes (Wilson 1927; it stays inside [0, 1] and keeps close to its nominal
coverage at small n and rates near 0 or 1, where the normal "Wald" interval does not), from
scipy's ``binomtest(...).proportion_ci(method="wilson")``. A spread over runs or training seeds is
given only where there are several (:func:`spread`), never as a zero.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from scipy import stats

__all__ = ["CONFIDENCE", "macro_interval", "spread", "wilson_interval"]

#: The confidence level of every interval in the reports.
CONFIDENCE = 0.95


def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of ``successes`` out of ``n`` episodes, in percent.

    Raises:
        ValueError: ``n < 1`` or ``successes`` outside ``[0, n]``.
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n and n >= 1, got successes={successes}, n={n}")
    ci = stats.binomtest(int(successes), int(n)).proportion_ci(confidence, method="wilson")
    return 100.0 * float(ci.low), 100.0 * float(ci.high)


def macro_interval(
    counts: Sequence[tuple[int, int]], confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """A 95% interval of the macro-average of per-skill rates, ``counts`` = ``[(successes, n)]``.

    With the same ``n`` for every skill (what :func:`mopa_rl.eval.protocol.episode_plan` gives)
    the macro-average is the pooled rate, and its Wilson interval over all episodes is returned.
    Otherwise the normal interval of the stratified mean (variance ``sum p(1-p)/n / K^2``),
    clipped to [0, 100].
    """
    if not counts:
        raise ValueError("macro_interval needs at least one (successes, n) pair")
    sizes = {n for _, n in counts}
    if len(sizes) == 1:
        return wilson_interval(sum(k for k, _ in counts), sum(n for _, n in counts), confidence)
    rates = [k / n for k, n in counts]
    mean = sum(rates) / len(rates)
    se = math.sqrt(sum(p * (1 - p) / n for p, (_, n) in zip(rates, counts, strict=True)))
    half = float(stats.norm.ppf(0.5 + confidence / 2)) * se / len(counts)
    return 100.0 * max(0.0, mean - half), 100.0 * min(1.0, mean + half)


def spread(values: Sequence[float], ddof: int = 0) -> float | None:
    """Standard deviation of ``values`` (``ddof`` 0: over evaluation runs, as the paper's
    protocol; 1: the sample std over training seeds), or None for fewer than two values."""
    if len(values) < 2:
        return None
    m = sum(values) / len(values)
    return math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - ddof))
