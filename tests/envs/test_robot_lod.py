"""Robot mesh LOD: decimation keeps shape and colours, the cached URDF keeps the physics, and an
env built with it simulates exactly as the original while rendering from fewer triangles."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from mopa_rl.envs import make_env, robot_lod
from mopa_rl.envs.robot_lod import decimate_mesh, lod_urdf

BLUE, WHITE = (0, 129, 193), (255, 255, 255)


def _banded_sphere() -> trimesh.Trimesh:
    """A sphere stored as a textured export would be (three vertices per triangle), with a
    two-colour texture: a blue band around the equator on white."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    soup = sphere.vertices[sphere.faces].reshape(-1, 3)
    faces = np.arange(len(soup)).reshape(-1, 3)
    uv = np.stack([np.full(len(soup), 0.5), (soup[:, 2] + 1) / 2], axis=1)
    texture = np.full((64, 4, 3), WHITE, dtype=np.uint8)
    texture[24:40] = BLUE  # rows of the image: v in roughly [0.375, 0.625]
    from PIL import Image

    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(texture))
    visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return trimesh.Trimesh(soup, faces, visual=visual, process=False)


def test_decimation_keeps_area_and_the_texture_colours() -> None:
    mesh = _banded_sphere()
    parts = decimate_mesh(mesh, 0.25)
    faces = sum(len(p.faces) for p, _ in parts)
    assert 0.15 * len(mesh.faces) <= faces <= 0.35 * len(mesh.faces)
    area = sum(p.area for p, _ in parts)
    assert area == pytest.approx(mesh.area, rel=0.05)  # no torn-off islands or holes
    colours = sorted(tuple(int(c) for c in rgba[:3]) for _, rgba in parts)
    assert colours == sorted([BLUE, WHITE])
    blue = next(p for p, rgba in parts if tuple(rgba[:3]) == BLUE)
    assert np.abs(blue.vertices[:, 2]).max() < 0.45  # the band stays around the equator


def test_keep_outside_the_unit_interval_is_refused(tmp_path: Path) -> None:
    for bad in (0.0, 1.0, 1.5, -0.1):
        with pytest.raises(ValueError, match=r"robot_mesh_keep=.*\(0, 1\)"):
            lod_urdf("fetch", bad, root=tmp_path)
    with pytest.raises(ValueError, match="only the 'fetch' robot"):
        lod_urdf("panda", 0.25, root=tmp_path)


def test_lod_urdf_decimates_visuals_and_keeps_the_original_collisions(tmp_path: Path) -> None:
    urdf = lod_urdf("fetch", 0.25, root=tmp_path)
    text = urdf.read_text()
    visuals = re.findall(r"<visual>.*?</visual>", text, re.S)
    collisions = re.findall(r"<collision>.*?</collision>", text, re.S)
    assert visuals and collisions
    for block in visuals:
        for name in re.findall(r'filename="([^"]+)"', block):
            assert name.startswith("meshes/") and (urdf.parent / name).is_file(), name
    from mani_skill.agents.robots.fetch.fetch import Fetch

    source = Path(Fetch.urdf_path)
    original = re.findall(r"<collision>.*?</collision>", source.read_text(), re.S)
    assert len(collisions) == len(original)
    for ours, theirs in zip(collisions, original, strict=True):
        (path,) = re.findall(r'filename="([^"]+)"', ours)
        (rel,) = re.findall(r'filename="([^"]+)"', theirs)
        assert Path(path) == (source.parent / rel).resolve() and Path(path).is_file()
    # joints, limits and inertias: the text outside <visual> / <collision> is the source's
    strip = lambda t: re.sub(r"<(visual|collision)>.*?</\1>", "", t, flags=re.S)  # noqa: E731
    assert strip(text) == strip(source.read_text())
    manifest = json.loads((urdf.parent / "manifest.json").read_text())
    assert manifest["faces_after"] < 0.35 * manifest["faces_before"]
    # cached: a second call reuses the folder; no temporary build folder is left behind
    stamp = urdf.stat().st_mtime_ns
    assert lod_urdf("fetch", 0.25, root=tmp_path) == urdf and urdf.stat().st_mtime_ns == stamp
    assert [p.name for p in tmp_path.iterdir()] == [urdf.parent.name]


def test_an_interrupted_build_leaves_nothing(tmp_path: Path, monkeypatch) -> None:
    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(robot_lod, "_decimate_file", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        lod_urdf("fetch", 0.3, root=tmp_path)
    assert list(tmp_path.iterdir()) == []


def _rollout(env, steps: int = 6) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    td = env.reset(seed=5)
    gen = torch.Generator().manual_seed(0)
    states, images = [], []
    for _ in range(steps):
        action = (torch.rand(1, env.embodiment.action_dim, generator=gen) * 2 - 1) * 0.5
        td = env.step(td.set("action", action))["next"]
        states.append(td["observation", "state"].clone())
        if env.obs_mode != "state":
            images.append(td["observation", "image", "fetch_head"].float())
    return states, images


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_env_with_mesh_lod_simulates_the_same_and_renders_close() -> None:
    full = make_env("MiniHAB-PickApple-v0", obs_mode="rgb")
    lite = make_env("MiniHAB-PickApple-v0", obs_mode="rgb", robot_mesh_keep=0.25)
    try:
        assert (
            type(lite.gym_env.unwrapped.agent).urdf_path
            != type(full.gym_env.unwrapped.agent).urdf_path
        )
        s_full, i_full = _rollout(full)
        s_lite, i_lite = _rollout(lite)
    finally:
        full.close()
        lite.close()
    for a, b in zip(s_full, s_lite, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # collision geometry unchanged
    diff = torch.stack([(a - b).abs().mean() for a, b in zip(i_full, i_lite, strict=True)])
    assert 0 < float(diff.mean()) < 20  # the pictures differ, a little (0-255 scale)
