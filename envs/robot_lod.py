"""Cheaper rendering: the robot's visual meshes decimated once, cached in the asset folder.

On a CPU (lavapipe), most of a camera frame is vertex work, not pixels: Fetch's visual meshes
hold 128k triangles, and MiniHAB's two 128 px cameras cost about 40 ms per frame with them
and about 7.5 ms with the robot hidden (``docs/results.md``). Rendering the robot from meshes
with a fraction ``keep`` of their triangles is the lever.

:func:`lod_urdf` writes, once per ``keep``, a copy of the robot's URDF whose ``<visual>`` meshes are
decimated (quadric edge collapse, ``fast_simplification``: the library behind trimesh's and
PyVista's decimation; textures baked into flat colour regions, see :func:`decimate_mesh`), into
``$MS_ASSET_DIR/mopa_rl/robot_lod/``; the
collision meshes, joints, inertias and the SRDF are the original ones, so the simulation is
unchanged and only the pictures differ. The folder is built under a temporary name and renamed
into place, so an interrupted build leaves nothing half-written, and two processes building at
once end up with one complete copy. Nothing is downloaded: the source is the robot description
ManiSkill ships in its package.

:func:`lod_agent` returns the ManiSkill agent class to pass as ``robot_uids``;
:func:`mopa_rl.envs.make_env` does it for ``robot_mesh_keep=...``.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import tempfile
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["LOD_VERSION", "decimate_mesh", "lod_agent", "lod_dir", "lod_urdf"]

#: Bumped whenever the way meshes are decimated changes, so that old caches are not reused.
LOD_VERSION = 5
#: Meshes with fewer triangles are copied as they are (decimating a bracket buys nothing).
_MIN_FACES = 200
#: Colour regions with fewer faces than this (or 1% of the mesh) join the largest region.
_MIN_REGION = 50
_MESH_ATTR = re.compile(r'filename="([^"]+)"')
_VISUAL = re.compile(r"<visual>.*?</visual>", re.S)
_COLLISION = re.compile(r"<collision>.*?</collision>", re.S)


def _check_keep(keep: float) -> float:
    keep = float(keep)
    if not 0.0 < keep < 1.0:
        raise ValueError(
            f"robot_mesh_keep={keep}: the share of triangles to keep must lie in (0, 1) "
            "(null keeps the original meshes)"
        )
    return keep


def _simplify(mesh: Any, keep: float) -> Any:
    """Quadric decimation of an untextured mesh whose vertices are merged by position."""
    import fast_simplification
    import trimesh

    m = mesh.copy()
    m.merge_vertices(merge_tex=True, merge_norm=True)
    if len(m.faces) < _MIN_FACES:
        return m
    points, faces = fast_simplification.simplify(m.vertices, m.faces, target_reduction=1.0 - keep)
    return trimesh.Trimesh(points, faces, process=False)


def _srgb_to_linear(rgba: np.ndarray) -> np.ndarray:
    """A texel (sRGB-encoded, as textures are) as the linear colour factor glTF expects."""
    c = rgba[:3].astype(np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.append(lin, rgba[3] / 255.0)


def _face_colours(mesh: Any) -> np.ndarray:
    """``(F, 4)`` uint8: the texture sampled at each face's UV centroid (or the material colour)."""
    import trimesh

    visual = mesh.visual
    material = getattr(visual, "material", None)
    uv = getattr(visual, "uv", None)
    texture = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
    if texture is not None and uv is not None and len(uv) == len(mesh.vertices):
        colours = trimesh.visual.uv_to_color(uv[mesh.faces].mean(axis=1), texture)
    else:
        base = getattr(material, "baseColorFactor", None)
        if base is None:
            base = getattr(material, "main_color", [200, 200, 200, 255])
        colours = np.tile(np.asarray(base, dtype=np.uint8), (len(mesh.faces), 1))
    return np.asarray(colours, dtype=np.uint8)


def decimate_mesh(mesh: Any, keep: float, levels: int = 8) -> list[tuple[Any, np.ndarray]]:
    """Decimate a (textured) ``trimesh.Trimesh`` to about ``keep`` of its triangles.

    Fetch's textures are a few flat colours (white shells with a blue band, grey parts), and
    UV seams cut a textured mesh into thousands of islands that decimation tears apart (holes)
    or smears (bands in the wrong place). So the texture is baked first: each face takes the
    colour under its UV centroid, colours are grouped (``levels`` steps per channel; slivers join
    the largest group), and each colour region, its vertices merged by position, is decimated on
    its own and rendered with a flat material of its mean colour. (``fast_simplification``'s
    ``preserve_border`` is not used: on these meshes it dropped most of a region's area.)

    Returns:
        ``[(mesh, rgba uint8 (4,)), ...]``: one untextured mesh per colour region.
    """
    keep = _check_keep(keep)
    colours = _face_colours(mesh)
    step = 256 // levels
    key = (colours[:, :3] // step).astype(np.int64) @ np.array([levels * levels, levels, 1])
    # Slivers of a few faces (anti-aliased texels along a band's edge) join the largest region:
    # each region is one more draw call per camera, and draw calls cost on lavapipe.
    values, counts = np.unique(key, return_counts=True)
    small = values[counts < max(_MIN_REGION, int(0.01 * len(key)))]
    key[np.isin(key, small)] = values[np.argmax(counts)]
    parts = []
    for k in np.unique(key):
        faces = np.flatnonzero(key == k)
        region = mesh.submesh([faces], append=True, repair=False)
        rgba = colours[faces].astype(np.float64).mean(axis=0).round().astype(np.uint8)
        parts.append((_simplify(region, keep), rgba))
    return parts


def _decimate_file(src: Path, dst_dir: Path, keep: float) -> tuple[str, int, int]:
    """Write the decimated copy of one visual mesh file; returns (file name, faces in, out)."""
    import trimesh

    if src.suffix.lower() in (".stl",):  # geometry only: its colour is the URDF's <material>
        mesh = trimesh.load(src, force="mesh")
        out = _simplify(mesh, keep)
        dst = dst_dir / f"{src.stem}.stl"
        out.export(dst)
        return dst.name, len(mesh.faces), len(out.faces)
    source = trimesh.load(src, force="scene")
    scene = trimesh.Scene()
    before = after = 0
    for node in source.graph.nodes_geometry:
        transform, name = source.graph[node]
        geom = source.geometry[name]
        before += len(geom.faces)
        roughness = getattr(getattr(geom.visual, "material", None), "roughnessFactor", None)
        for i, (part, rgba) in enumerate(decimate_mesh(geom, keep)):
            part.visual = trimesh.visual.TextureVisuals(
                material=trimesh.visual.material.PBRMaterial(
                    baseColorFactor=_srgb_to_linear(rgba),
                    metallicFactor=0.0,
                    doubleSided=True,
                    roughnessFactor=1.0 if roughness is None else float(roughness),
                )
            )
            scene.add_geometry(part, geom_name=f"{name}_{i}", transform=transform)
            after += len(part.faces)
    dst = dst_dir / f"{src.stem}.glb"
    scene.export(dst)
    return dst.name, before, after


def _robot_description(robot: str) -> tuple[Path, Path]:
    """(URDF, SRDF) of a robot ManiSkill ships in its package."""
    if robot != "fetch":
        raise ValueError(f"robot_mesh_keep: only the 'fetch' robot has a mesh LOD, got {robot!r}")
    from mani_skill.agents.robots.fetch.fetch import Fetch

    urdf = Path(Fetch.urdf_path)
    return urdf, urdf.with_suffix(".srdf")


def lod_dir(robot: str, keep: float, root: Path | None = None) -> Path:
    """Where :func:`lod_urdf` keeps the decimated copy (``$MS_ASSET_DIR/mopa_rl/robot_lod/...``)."""
    keep = _check_keep(keep)
    if root is None:
        import mani_skill

        root = Path(mani_skill.ASSET_DIR).parent / "mopa_rl" / "robot_lod"
    return Path(root) / f"{robot}-keep{keep:g}-v{LOD_VERSION}"


def lod_urdf(robot: str = "fetch", keep: float = 0.1, root: Path | None = None) -> Path:
    """The robot's URDF with decimated visual meshes (built on first use, then reused).

    Args:
        robot: robot name (``"fetch"``).
        keep: share of each visual mesh's triangles to keep, in ``(0, 1)``.
        root: cache folder (default ``$MS_ASSET_DIR/mopa_rl/robot_lod``).

    Returns:
        the path of the URDF; next to it ``meshes/``, the SRDF and ``manifest.json`` (triangles
        before/after per mesh, library versions).
    """
    target = lod_dir(robot, keep, root)
    urdf_out = target / Path(_robot_description(robot)[0]).name
    if urdf_out.is_file():
        return urdf_out
    src_urdf, src_srdf = _robot_description(robot)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        _build(src_urdf, src_srdf, tmp, keep)
        try:
            os.rename(tmp, target)
        except OSError:  # another process finished first: keep its copy
            if not urdf_out.is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return urdf_out


def _build(src_urdf: Path, src_srdf: Path, out: Path, keep: float) -> None:
    import fast_simplification
    import trimesh

    meshes = out / "meshes"
    meshes.mkdir()
    base = src_urdf.parent
    done: dict[str, tuple[str, int, int]] = {}

    def visual(match: re.Match) -> str:
        def repl(m: re.Match) -> str:
            rel = m.group(1)
            if rel not in done:
                done[rel] = _decimate_file(base / rel, meshes, keep)
            return f'filename="meshes/{done[rel][0]}"'

        return _MESH_ATTR.sub(repl, match.group(0))

    def collision(match: re.Match) -> str:  # the original files, by absolute path
        return _MESH_ATTR.sub(
            lambda m: f'filename="{(base / m.group(1)).resolve()}"', match.group(0)
        )

    text = src_urdf.read_text()
    text = _COLLISION.sub(collision, _VISUAL.sub(visual, text))
    (out / src_urdf.name).write_text(text)
    shutil.copy2(src_srdf, out / src_srdf.name)
    manifest = {
        "source": str(src_urdf),
        "keep": keep,
        "lod_version": LOD_VERSION,
        "fast_simplification": getattr(fast_simplification, "__version__", "unknown"),
        "trimesh": trimesh.__version__,
        "faces": {rel: {"file": f, "before": b, "after": a} for rel, (f, b, a) in done.items()},
        "faces_before": sum(b for _, b, _ in done.values()),
        "faces_after": sum(a for _, _, a in done.values()),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))


class _QuietLODWarning(logging.Filter):
    """Drops ManiSkill's "<class ...FetchMeshLOD...> is not in the task's list of supported robots"
    warning, printed at every env build: the class is Fetch with other visual meshes."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not ("FetchMeshLOD" in message and "supported robots" in message)


@cache
def lod_agent(robot: str = "fetch", keep: float = 0.1) -> type:
    """The ManiSkill agent class of ``robot`` rendered from :func:`lod_urdf` meshes (same uid,
    controllers, cameras and collision geometry); pass it to ``gym.make`` as ``robot_uids``."""
    from mani_skill import logger
    from mani_skill.agents.robots.fetch.fetch import Fetch

    urdf = lod_urdf(robot, keep)
    logger.addFilter(_QuietLODWarning())
    return type(f"FetchMeshLOD{round(keep * 1000):03d}", (Fetch,), {"urdf_path": str(urdf)})
