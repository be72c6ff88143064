"""Camera rendering cost on a CPU: the original robot meshes against decimated ones.

For each ``robot_mesh_keep`` (null = the original meshes), one MiniHAB env in RGB mode (two 128 px
cameras) steps with the same seeded random actions from the same seeds; measured alternately
``repeats`` times, median reported:

  - raw gymnasium steps/s (simulation + both cameras, what every rendered step costs),
  - the ``render`` share: the same loop in state mode gives the simulation's own cost,
  - the mean absolute pixel difference (0-255) of both cameras against the original meshes, on
    every step of those episodes (the simulation is the same, so the pictures are comparable).

Prints a markdown table and writes it (plus JSON and one side-by-side image per setting) to ``out``.

    python scripts/bench/render.py                                   # keep=[null, 0.25]
    python scripts/bench/render.py 'keep=[null,0.5,0.25,0.15]' steps=60 repeats=3
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf


@dataclass
class BenchRenderConfig:
    skill: str = "MiniHAB-PickApple-v0"
    keep: list[Any] = field(default_factory=lambda: [None, 0.25])
    """Shares of the robot's visual triangles (null: the original meshes, the reference)."""
    steps: int = 40
    """Steps per timed loop."""
    repeats: int = 3
    seeds: list[int] = field(default_factory=lambda: [11, 12])
    """Episodes compared pixel by pixel (8 steps each)."""
    out: str = "bench_out/render"


ConfigStore.instance().store(name="bench_render_schema", node=BenchRenderConfig)


def _actions(n: int, dim: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 1, dim, generator=gen) * 2 - 1) * 0.5


def _steps_per_s(env: Any, actions: torch.Tensor) -> float:
    gym_env = env.gym_env
    robot = env.embodiment.to_robot_action(actions)
    gym_env.reset(seed=0)
    t = time.perf_counter()
    for a in robot:
        _, _, terminated, truncated, _ = gym_env.step(a)
        if bool((terminated | truncated).any()):
            gym_env.reset()
    return len(robot) / (time.perf_counter() - t)


def _frames(env: Any, seeds: list[int]) -> torch.Tensor:
    """``(episodes, 8, cameras, 3, H, W)`` float images of seeded episodes."""
    out = []
    for seed in seeds:
        td = env.reset(seed=seed)
        steps = []
        for a in _actions(8, env.embodiment.action_dim, seed):
            td = env.step(td.set("action", a))["next"]
            steps.append(torch.stack([td["observation", "image", c][0] for c in env.cameras]))
        out.append(torch.stack(steps))
    return torch.stack(out).float()


@hydra.main(version_base="1.3", config_path="../../configs", config_name="bench_render")
def main(dcfg: Any) -> None:
    from mopa_rl.envs import make_env

    cfg: BenchRenderConfig = OmegaConf.to_object(dcfg)
    keeps = [None if k in (None, "null") else float(k) for k in cfg.keep]
    if None not in keeps:
        keeps.insert(0, None)  # the reference row
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    envs = {k: make_env(cfg.skill, obs_mode="rgb", robot_mesh_keep=k) for k in keeps}
    state_env = make_env(cfg.skill, obs_mode="state")
    try:
        dim = state_env.embodiment.action_dim
        actions = _actions(cfg.steps, dim, 0)
        for env in (*envs.values(), state_env):
            _steps_per_s(env, actions[:5])  # warm-up: shaders, first calls
        rates: dict[Any, list[float]] = {k: [] for k in [*keeps, "state"]}
        for _ in range(cfg.repeats):  # alternate, so a busy neighbour hurts every row alike
            for k, env in envs.items():
                rates[k].append(_steps_per_s(env, actions))
            rates["state"].append(_steps_per_s(state_env, actions))
        frames = {k: _frames(env, cfg.seeds) for k, env in envs.items()}
        faces = {k: _faces(k) for k in keeps}
    finally:
        for env in (*envs.values(), state_env):
            env.close()
    sim_s = 1.0 / statistics.median(rates["state"])
    ref = frames[None]
    rows = []
    for k in keeps:
        fps = statistics.median(rates[k])
        diff = (frames[k] - ref).abs()
        rows.append(
            {
                "robot_mesh_keep": k,
                "robot_triangles": faces[k],
                "rgb_steps_per_s": fps,
                "speedup": fps / statistics.median(rates[None]),
                "render_ms_per_step": 1000 * (1.0 / fps - sim_s),
                "mean_abs_pixel_diff": float(diff.mean()),
                "mean_abs_pixel_diff_per_camera": [
                    float(diff[:, :, i].mean()) for i in range(diff.shape[2])
                ],
            }
        )
        _save_strip(out / f"frames_keep{k if k is not None else 'orig'}.png", ref, frames[k])
    cams = ", ".join(envs[None].cameras)
    lines = [
        f"{cfg.skill}, RGB ({cams}), CPU rendering, {torch.get_num_threads()} torch thread(s); "
        f"state-mode step {1000 * sim_s:.1f} ms; median of {cfg.repeats} alternating loops of "
        f"{cfg.steps} steps; pixel difference over {len(cfg.seeds)} x 8 steps",
        "",
        "| robot meshes | robot triangles | RGB steps/s | speed-up | rendering ms/step | mean abs pixel diff (per camera) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        name = "original" if r["robot_mesh_keep"] is None else f"keep {r['robot_mesh_keep']:g}"
        per_cam = ", ".join(f"{d:.2f}" for d in r["mean_abs_pixel_diff_per_camera"])
        lines.append(
            f"| {name} | {r['robot_triangles']} | {r['rgb_steps_per_s']:.1f} | {r['speedup']:.2f}x "
            f"| {r['render_ms_per_step']:.1f} | {r['mean_abs_pixel_diff']:.2f} ({per_cam}) |"
        )
    table = "\n".join(lines)
    print("\n" + table)
    (out / "bench_render.md").write_text(table + "\n")
    (out / "bench_render.json").write_text(json.dumps(rows, indent=1))


def _faces(keep: float | None) -> int:
    """Triangles of the robot's visual meshes at this setting."""
    from mopa_rl.envs.robot_lod import lod_urdf

    manifest = json.loads(
        (lod_urdf("fetch", keep if keep else 0.5).parent / "manifest.json").read_text()
    )
    return int(manifest["faces_after" if keep else "faces_before"])


def _save_strip(path: Path, ref: torch.Tensor, other: torch.Tensor) -> None:
    """Last step of the first episode: each camera, original then this setting, side by side."""
    import imageio.v3 as iio

    tiles = []
    for cam in range(ref.shape[2]):
        tiles += [ref[0, -1, cam], other[0, -1, cam]]
    strip = torch.cat(tiles, dim=-1).permute(1, 2, 0).clamp(0, 255).byte().numpy()
    iio.imwrite(path, np.ascontiguousarray(strip))


if __name__ == "__main__":
    main()
