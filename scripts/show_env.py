"""A short Fetch rollout in ManiSkill through mopa-rl's TorchRL env, saved as an image
strip and a video of the head and hand cameras.

    python scripts/show_env.py                    # PickCube-v1; env=minihab_pick_apple for MiniHAB
    python scripts/show_env.py steps=80 env=pick_cube_fetch out=my_dir
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from mopa_rl import keys
from mopa_rl.envs.config import EnvConfig, make_env_from_config, register_env_configs
from mopa_rl.media import save_image_strip, save_video, side_by_side


@dataclass
class ShowEnvConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    steps: int = 60
    """Control steps (20 Hz)."""
    seed: int = 0
    out: str = "show_env_out"
    fps: int = 20


register_env_configs()
ConfigStore.instance().store(name="show_env_schema", node=ShowEnvConfig)


class WavePolicy:
    """A smooth scripted whole-body motion (arm sweep, torso dip, base turn), so the cameras move."""

    def __init__(self, action_dim: int) -> None:
        self.action_dim, self.t = action_dim, 0

    def __call__(self, td: Any) -> Any:
        phase = 2 * math.pi * self.t / 40
        a = torch.zeros(*td.batch_size, self.action_dim)
        a[..., 0] = 0.8 * math.sin(phase)  # shoulder pan
        a[..., 1] = 0.5 * math.cos(phase)  # shoulder lift
        a[..., 3] = 0.6 * math.sin(2 * phase)  # elbow
        a[..., 7] = 1.0 if math.sin(phase) > 0 else -1.0  # open / close the gripper
        a[..., 8] = -0.3 * math.cos(phase)  # torso
        a[..., 10] = 0.6  # base yaw rate: turn on the spot
        self.t += 1
        return td.set("action", a)


@hydra.main(version_base="1.3", config_path="../configs", config_name="show_env")
def main(cfg: Any) -> None:
    qs: ShowEnvConfig = OmegaConf.to_object(cfg)
    out = Path(qs.out)
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"[show_env] building {qs.env.env_id} ({qs.env.obs_mode}, Fetch, CPU rendering)...",
        flush=True,
    )
    t0 = time.perf_counter()
    env = make_env_from_config(qs.env, seed=qs.seed)
    print(
        f"[show_env] env ready in {time.perf_counter() - t0:.1f} s; rolling out {qs.steps} steps",
        flush=True,
    )
    t0 = time.perf_counter()
    roll = env.rollout(
        qs.steps, policy=WavePolicy(env.embodiment.action_dim), break_when_any_done=False
    )
    rate = qs.steps / (time.perf_counter() - t0)
    env.close()
    frames = {cam: roll[keys.image_key(cam)][0] for cam in env.cameras}
    strip = save_image_strip(frames, out / "cameras.png")
    video = save_video(side_by_side(frames), out / "cameras.mp4", fps=qs.fps)
    state = roll[keys.STATE_KEY][0]
    print(
        f"[show_env] {qs.steps} steps at {rate:.1f} steps/s; state {tuple(state.shape[1:])}, "
        f"action {tuple(roll['action'].shape[2:])}, cameras {list(frames)}"
    )
    print(
        f"[show_env] instruction: {env.instruction[0]!r}; episode seed {int(roll['episode_seed'][0, 0])}"
    )
    print(f"[show_env] wrote {strip} and {video}")


if __name__ == "__main__":
    main()
