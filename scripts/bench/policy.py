"""Benchmark the MoPA policy: parameter counts, a training step, a chunk, and the chunk-cost check.

    python scripts/bench/policy.py                          # tiny preset on CPU, batch 64
    python scripts/bench/policy.py --model qwen3vl_2b_random --device cuda   # random-init 2B, bf16
    python scripts/bench/policy.py --model qwen3vl_2b --device cuda \\
        --override model.backbone.pretrained_dir=/path/to/Qwen3-VL-2B-Instruct

The model config is composed from ``configs/model/<model>.yaml`` (Hydra), so the benchmark runs
exactly the presets training uses. The chunk check: sampling one chunk should cost one backbone
pass plus ``N`` decoder evaluations, i.e. at most 10% over ``t_backbone + N * t_decoder`` measured
alone.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from tensordict import NonTensorStack, TensorDict

from mopa_rl.models import MoPAPolicy, make_policy, register_configs
from mopa_rl.models.config import PolicyConfig, to_policy_config
from mopa_rl.objectives.flow_matching import CoupledFlowMatchingLoss

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SKILLS = (
    "pick the apple",
    "pick the bowl",
    "place the apple",
    "open the fridge",
    "close the drawer",
)


def load_config(model: str, overrides: list[str]) -> PolicyConfig:
    """Compose ``configs/model/<model>.yaml`` with ``model.*`` overrides."""
    register_configs()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return to_policy_config(compose(overrides=[f"+model={model}", *overrides]).model)


def parameter_counts(policy: MoPAPolicy) -> dict[str, int]:
    """Parameters per part of the policy."""
    bb = policy.perception.backbone
    head = policy.action_head

    def count(module_or_params) -> int:
        params = (
            module_or_params.parameters()
            if hasattr(module_or_params, "parameters")
            else module_or_params
        )
        return sum(p.numel() for p in params)

    banks = [getattr(policy.perception, n) for n in policy.perception.bank_names]
    counts = {
        "backbone.vision": count(bb.visual),
        "backbone.text (incl. embeddings)": count(bb.language_model),
        "query banks": count(banks),
        "projectors Phi^q": count(head.phi),
        "state encoders + type embeddings": count(head.state_enc) + count(head.state_type),
        "action encoders (+pos, time)": count(head.action_enc),
        "decoder blocks": count(head.decoder.blocks),
        "decoder flow-time embedding": count(head.decoder.time_embed),
        "velocity heads": count(head.head),
    }
    counts["total"] = count(policy)
    return counts


def make_batch(
    cfg: PolicyConfig, policy: MoPAPolicy, batch: int, device: torch.device
) -> TensorDict:
    h, w = cfg.image_size
    images = {
        cam: torch.randint(0, 256, (batch, 3, h, w), dtype=torch.uint8, device=device)
        for cam in policy.cameras
    }
    return TensorDict(
        {
            "observation": {
                "image": images,
                "state": torch.randn(batch, cfg.state_dim, device=device),
            },
            "language_instruction": NonTensorStack(
                *[SKILLS[i % len(SKILLS)] for i in range(batch)]
            ),
            "vla_action": {
                "chunk": torch.randn(
                    batch, cfg.chunk_size, policy.embodiment.action_dim, device=device
                )
            },
            "action_is_pad": torch.zeros(batch, cfg.chunk_size, dtype=torch.bool, device=device),
        },
        batch_size=[batch],
        device=device,
    )


def timed(
    fns: dict[str, Callable[[], object]], device: torch.device, repeats: int, warmup: int = 1
) -> dict[str, float]:
    """Median wall time (s) of each ``fn()``, measured round-robin so that load drift on a
    shared machine hits every part alike (CUDA is synchronized around each call)."""

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            sync()
            start = time.perf_counter()
            fn()
            sync()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(t) for name, t in times.items()}


def bench_training(policy, cfg, batch, device, repeats) -> dict[str, float]:
    """One optimizer step (forward, backward, AdamW) and its parts measured alone: backbone
    (+ query banks) and action head (one decoder evaluation), forward and forward+backward."""
    loss_fn = CoupledFlowMatchingLoss(policy)
    opt = torch.optim.AdamW([p for p in loss_fn.parameters() if p.requires_grad], lr=1e-4)
    td = make_batch(cfg, policy, batch, device)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        loss_fn(td)["loss"].backward()
        opt.step()

    cond = policy.encode(td).detach()
    a_man = torch.randn(batch, cfg.chunk_size, policy.embodiment.d_man, device=device)
    a_mob = torch.randn(batch, cfg.chunk_size, policy.embodiment.d_mob, device=device)
    tau = torch.rand(batch, device=device)

    def backbone_fwd_bwd() -> None:  # gradients of a surrogate: only the cost matters
        out = policy.encode(td)
        (out["manip_query_states"].sum() + out["mobile_query_states"].sum()).backward()

    def decoder_fwd_bwd() -> None:
        u_man, u_mob = policy.velocity(cond, a_man, a_mob, tau)
        (u_man.sum() + u_mob.sum()).backward()

    fns = {
        "train_step_s": step,
        "train_backbone_forward_s": lambda: policy.encode(td),
        "train_decoder_forward_s": lambda: policy.velocity(cond, a_man, a_mob, tau),
        "train_backbone_fwd_bwd_s": backbone_fwd_bwd,
        "train_decoder_fwd_bwd_s": decoder_fwd_bwd,
    }
    out = timed(fns, device, repeats)
    opt.zero_grad(set_to_none=True)
    return out


@torch.inference_mode()
def bench_chunk(policy, cfg, device, repeats) -> dict[str, float]:
    """One chunk at batch 1 and its parts: one backbone pass, one decoder evaluation."""
    td = make_batch(cfg, policy, 1, device).exclude(("vla_action", "chunk"), "action_is_pad")
    cond = policy.encode(td)
    a_man, a_mob = policy.sample_noise(1)
    tau = torch.zeros(1, device=device)
    fns = {
        "chunk_s": lambda: policy.sample_chunk(td),
        "chunk_backbone_s": lambda: policy.encode(td),
        "chunk_decoder_eval_s": lambda: policy.velocity(cond, a_man, a_mob, tau),
    }
    out = timed(fns, device, repeats)
    parts = out["chunk_backbone_s"] + cfg.num_inference_steps * out["chunk_decoder_eval_s"]
    out["chunk_parts_sum_s"] = parts
    out["chunk_overhead"] = out["chunk_s"] / parts - 1.0
    return out


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--model", default="tiny", help="configs/model/<name>.yaml (default: tiny)")
    p.add_argument(
        "--override", action="append", default=[], help="e.g. model.variant=shared_query"
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch", type=int, default=64, help="training batch size (paper: 64)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--skip-train", action="store_true", help="only the chunk benchmark")
    p.add_argument(
        "--params-only",
        action="store_true",
        help="build on the meta device (nothing allocated) and only count parameters",
    )
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    return p.parse_args()


def report(results: dict[str, object], num_steps: int) -> None:
    for name, n in results["parameters"].items():
        print(f"  params {name:<36s} {n:>14,d}")
    for key, value in results.items():
        if key.endswith("_s"):
            print(f"  {key:<28s} {value * 1e3:10.2f} ms")
    if "chunk_overhead" in results:
        verdict = "PASS" if results["chunk_check_passed"] else "FAIL"
        print(
            f"  chunk = {results['chunk_s'] * 1e3:.2f} ms vs backbone + {num_steps} x decoder = "
            f"{results['chunk_parts_sum_s'] * 1e3:.2f} ms: overhead "
            f"{results['chunk_overhead']:+.1%} ({verdict}, limit +10%)"
        )


def main() -> None:
    args = parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)
    cfg = load_config(args.model, args.override)
    # Build in place: a 2B backbone is initialized on the GPU (or nowhere, on meta), not on the CPU.
    with torch.device("meta") if args.params_only else device:
        policy = make_policy(cfg)
    results: dict[str, object] = {"model": args.model, "device": str(device)}
    results |= {"dtype": cfg.backbone.dtype, "parameters": parameter_counts(policy)}
    if not args.params_only:
        policy.to(device)  # the normalizers are always made on the CPU
        if not args.skip_train:
            results |= bench_training(policy.train(), cfg, args.batch, device, args.repeats)
        results |= bench_chunk(policy.eval(), cfg, device, args.repeats)
        results["chunk_check_passed"] = results["chunk_overhead"] <= 0.10
    report(results, cfg.num_inference_steps)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
