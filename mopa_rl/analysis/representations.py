"""Manip vs Mobile query states during inference (paper, RQ2): cosine similarity and t-SNE.

:func:`collect_query_states` runs :meth:`MoPAPolicy.encode` on frame batches and keeps
``H^Manip`` and ``H^Mob`` ``(N, q, D)``. :func:`summarize_states` computes, over *all* ``N * q``
states of each bank, the exact mean cosine similarity within each bank (pairs of distinct states,
the diagonal excluded) and across banks (from sums of unit vectors: no ``(Nq)^2`` matrix), the
per-slot matrix (mean over frames of the cosine between two slots of the same frame), and for the
figures a seeded subsample: the heatmap of its states ordered Manip then Mobile, and a t-SNE of
the unit-normalised states (Euclidean distance between unit vectors orders pairs as cosine
similarity does).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDictBase

from mopa_rl.models import MoPAPolicy
from mopa_rl.models.variants import get_variant

__all__ = [
    "QueryStates",
    "RepresentationSummary",
    "collect_query_states",
    "mean_cosines",
    "summarize_states",
]


@dataclass
class QueryStates:
    """Query states collected during inference.

    Attributes:
        manip, mobile: ``(N, q, D)`` float32 (``shared_query``: the same tensor).
        variant: the policy's variant.
        note: what the banks are when they are not two separate banks, else ``None``.
    """

    manip: torch.Tensor
    mobile: torch.Tensor
    variant: str
    note: str | None = None

    @property
    def frames(self) -> int:
        return int(self.manip.shape[0])


def collect_query_states(policy: MoPAPolicy, batches: Iterable[TensorDictBase]) -> QueryStates:
    """``policy.encode`` on every batch (no gradients); ``direct_vlm`` has no query bank."""
    variant = policy.cfg.variant
    banks = get_variant(variant).banks
    if banks == "none":
        raise ValueError(
            f"variant {variant!r} has no query banks (both branches read the VLM's prefix states): "
            "there are no Manip/Mobile query states to compare"
        )
    manip, mobile = [], []
    with torch.no_grad():
        for td in batches:
            enc = policy.encode(td)
            manip.append(enc["manip_query_states"].float().cpu())
            mobile.append(enc["mobile_query_states"].float().cpu())
    if not manip:
        raise ValueError("no frames to encode")
    note = None
    if banks == "shared":
        note = f"{variant}: both branches read one bank of 2q tokens, so 'manip' and 'mobile' are the same states"
    return QueryStates(torch.cat(manip), torch.cat(mobile), variant, note)


def mean_cosines(manip: torch.Tensor, mobile: torch.Tensor) -> dict[str, float | None]:
    """Exact mean cosine similarity within and across two sets of vectors ``(n, D)``, ``(m, D)``.

    Within a set the mean is over ordered pairs of distinct vectors: with unit vectors ``u_i``,
    ``sum_{i != j} u_i . u_j = |sum_i u_i|^2 - n``. ``None`` where a set has fewer than 2 vectors.
    """
    a = F.normalize(manip.double(), dim=-1)
    b = F.normalize(mobile.double(), dim=-1)
    sa, sb = a.sum(0), b.sum(0)
    na, nb = (a.norm(dim=-1) > 0).sum().item(), (b.norm(dim=-1) > 0).sum().item()

    def within(s: torch.Tensor, n_unit: int, n: int) -> float | None:
        return None if n < 2 else float((s.dot(s) - n_unit) / (n * (n - 1)))

    return {
        "manip_manip": within(sa, na, a.shape[0]),
        "mobile_mobile": within(sb, nb, b.shape[0]),
        "cross": float(sa.dot(sb) / (a.shape[0] * b.shape[0])),
    }


@dataclass
class RepresentationSummary:
    """Numbers and figure data of :func:`summarize_states`.

    Attributes:
        mean_cosine: ``manip_manip``, ``mobile_mobile`` (diagonal excluded), ``cross``.
        slot_cosine: ``(2q, 2q)`` Manip slots then Mobile slots, mean over frames.
        heatmap: ``(n, n)`` cosine of the subsampled states, the first ``heatmap_manip`` Manip.
        tsne: ``(m, 2)`` t-SNE of the subsampled states; ``tsne_is_manip`` ``(m,)`` bool.
        negative_cross_share: share of the heatmap's cross pairs with negative cosine.
    """

    mean_cosine: dict[str, float | None]
    slot_cosine: np.ndarray
    heatmap: np.ndarray
    heatmap_manip: int
    tsne: np.ndarray
    tsne_is_manip: np.ndarray
    negative_cross_share: float


def _subsample(x: torch.Tensor, k: int, g: torch.Generator) -> torch.Tensor:
    """``k`` rows of ``x`` drawn without replacement (in their original order)."""
    return x[torch.randperm(x.shape[0], generator=g)[:k].sort().values]


def summarize_states(
    states: QueryStates,
    *,
    heatmap_states: int = 512,
    tsne_points: int = 2000,
    perplexity: float = 30.0,
    tsne_iter: int = 1000,
    seed: int = 0,
) -> RepresentationSummary:
    """Cosine statistics over all states, and the heatmap / t-SNE of a seeded subsample.

    Args:
        heatmap_states, tsne_points: states shown, half from each bank (at most all of them).
        perplexity: t-SNE perplexity (lowered to ``(n - 1) / 3`` for few points).
    """
    if heatmap_states < 2 or tsne_points < 4:
        raise ValueError(
            f"heatmap_states={heatmap_states} must be >= 2 and tsne_points={tsne_points} >= 4"
        )
    d = states.manip.shape[-1]
    manip, mobile = states.manip.reshape(-1, d), states.mobile.reshape(-1, d)
    unit = F.normalize(torch.cat([states.manip, states.mobile], dim=1), dim=-1)  # (N, 2q, D)
    slot = (unit @ unit.transpose(1, 2)).mean(0)  # (2q, 2q)
    g = torch.Generator().manual_seed(seed)
    hm = [_subsample(x, heatmap_states // 2, g) for x in (manip, mobile)]
    hm_unit = F.normalize(torch.cat(hm), dim=-1)
    heatmap = (hm_unit @ hm_unit.T).clamp(-1.0, 1.0)
    cross = heatmap[: len(hm[0]), len(hm[0]) :]
    ts = [_subsample(x, tsne_points // 2, g) for x in (manip, mobile)]
    points = _tsne(F.normalize(torch.cat(ts), dim=-1).numpy(), perplexity, tsne_iter, seed)
    return RepresentationSummary(
        mean_cosine=mean_cosines(manip, mobile),
        slot_cosine=slot.clamp(-1.0, 1.0).numpy(),
        heatmap=heatmap.numpy(),
        heatmap_manip=len(hm[0]),
        tsne=points,
        tsne_is_manip=np.arange(len(points)) < len(ts[0]),
        negative_cross_share=float((cross < 0).float().mean()),
    )


def _tsne(x: np.ndarray, perplexity: float, max_iter: int, seed: int) -> np.ndarray:
    """``(n, D)`` -> ``(n, 2)`` with scikit-learn's t-SNE (PCA init: stable across seeds)."""
    from sklearn.manifold import TSNE

    if x.shape[0] < 4:
        raise ValueError(f"t-SNE needs at least 4 query states, got {x.shape[0]} (use more frames)")
    perplexity = min(perplexity, (x.shape[0] - 1) / 3)
    tsne = TSNE(
        n_components=2, perplexity=perplexity, init="pca", random_state=seed, max_iter=max_iter
    )
    return tsne.fit_transform(x.astype(np.float32))
