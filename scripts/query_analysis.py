"""Query representation analysis (paper, RQ2): do Manip and Mobile query states differ?

    python scripts/query_analysis.py checkpoint=RUN_DIR data_dir=DEMOS out=DIR
    python scripts/query_analysis.py checkpoint=RUN_DIR data_dir=DEMOS fraction=0.05 seed=1 out=DIR

Runs the policy's perception (``encode``) on a seeded ``fraction`` of the demo frames (default
20%, as in the paper) and collects ``H^Manip`` and ``H^Mob`` ``(N, q, D)``. Writes
DIR/cosine_heatmap.png (states ordered Manip then Mobile, a seeded subsample of
``heatmap_states``), DIR/tsne.png (``tsne_points`` states, coloured by bank) and
DIR/query_analysis.json: the exact mean within-bank (Manip-Manip, Mobile-Mobile, diagonal
excluded) and cross-bank cosine similarity over *all* collected states, the per-slot matrix,
counts and settings. ``direct_vlm`` has no query banks and is refused; for ``shared_query`` both
branches read the same bank (the JSON says so).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf


@dataclass
class QueryAnalysisConfig:
    checkpoint: str | None = None
    """A training run directory, a checkpoint directory or a policy directory."""
    data_dir: str | None = None
    """Folder of .h5 demo files (scripts/make_demos.py output)."""
    cache_dir: str | None = None
    """Converted-demo cache (null: the training default)."""
    fraction: float = 0.2
    """Share of the dataset's frames encoded, in (0, 1]."""
    seed: int = 0
    """Seeds the frame draw, the figure subsamples and t-SNE."""
    batch_size: int = 16
    heatmap_states: int = 512
    """Query states in the heatmap (half per bank)."""
    tsne_points: int = 2000
    """Query states in the t-SNE (half per bank)."""
    perplexity: float = 30.0
    tsne_iter: int = 1000
    ema: bool = True
    """Use the checkpoint's EMA weights when it has them."""
    device: str = "cpu"
    out: str = MISSING


ConfigStore.instance().store(name="query_analysis_schema", node=QueryAnalysisConfig)


@hydra.main(version_base="1.3", config_path="../configs", config_name="query_analysis")
def main(dcfg: Any) -> None:
    cfg: QueryAnalysisConfig = OmegaConf.to_object(dcfg)
    if not 0.0 < cfg.fraction <= 1.0:
        raise ValueError(f"fraction={cfg.fraction} must lie in (0, 1]")
    # Imported here: torch and transformers take seconds, a bad setting should not wait for them.
    from mopa_rl.analysis.reports import write_representation_report
    from mopa_rl.analysis.representations import collect_query_states, summarize_states
    from mopa_rl.analysis.sources import demo_batches, load_policy, open_demos, pick_rows

    policy, ckpt = load_policy(cfg.checkpoint, ema=cfg.ema, device=cfg.device)
    buffer = open_demos(cfg.data_dir, policy.cameras, cfg.cache_dir)
    rows = pick_rows(len(buffer), fraction=cfg.fraction, seed=cfg.seed)
    batches = (td for td, _ in demo_batches(buffer, rows, cfg.batch_size))
    states = collect_query_states(policy, batches)
    summary = summarize_states(
        states,
        heatmap_states=cfg.heatmap_states,
        tsne_points=cfg.tsne_points,
        perplexity=cfg.perplexity,
        tsne_iter=cfg.tsne_iter,
        seed=cfg.seed,
    )
    settings = {**asdict(cfg), "checkpoint": str(ckpt), "dataset_frames": len(buffer)}
    payload = write_representation_report(Path(cfg.out), states, summary, settings)
    c = payload["mean_cosine"]
    print(
        f"[query_analysis] {states.frames} of {len(buffer)} frames, variant {states.variant}: mean "
        f"cosine Manip-Manip {c['manip_manip']}, Mobile-Mobile {c['mobile_mobile']}, cross "
        f"{c['cross']:.4f}; wrote {cfg.out}/cosine_heatmap.png, tsne.png, query_analysis.json"
    )


if __name__ == "__main__":
    main()
