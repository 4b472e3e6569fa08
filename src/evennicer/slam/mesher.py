"""Mesh extraction (NICE-SLAM's): marching cubes of the occupancy at level 0 over the bound,
culled to space seen by the cameras, coloured by the colour decoder, small pieces removed."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
import trimesh

from ..geometry import PinholeCamera, project
from ..runs import atomic_path

SeenFn = Callable[[np.ndarray], np.ndarray]  # (M, 3) world points -> (M,) bool


def frustum_seen_fn(poses: Sequence[np.ndarray], camera: PinholeCamera,
                    depths: Sequence[np.ndarray | None] | None = None, depth_margin: float = 0.1,
                    chunk: int = 500_000) -> SeenFn:
    """A ``seen_fn``: a point is seen when it projects inside the image of at least one camera
    (c2w poses (4, 4)) in front of it. With depth maps (H, W) metres it must also lie no further
    than ``depth_margin`` behind the observed surface at its pixel (pixels with depth 0 do not
    count). NICE-SLAM's default culling is the frustum test alone."""
    w2cs = [np.linalg.inv(np.asarray(p, dtype=np.float64)) for p in poses]
    ds = list(depths) if depths is not None else [None] * len(w2cs)

    def seen(pts: np.ndarray) -> np.ndarray:
        out = np.zeros(len(pts), dtype=bool)
        for a in range(0, len(pts), chunk):
            p = pts[a:a + chunk].astype(np.float64)
            s = np.zeros(len(p), dtype=bool)
            for w2c, d in zip(w2cs, ds):
                uv, z = project(camera, w2c, p)
                iu = np.rint(uv[:, 0]).astype(np.int64)
                iv = np.rint(uv[:, 1]).astype(np.int64)
                ok = (z > 1e-6) & (iu >= 0) & (iu < camera.width) & (iv >= 0) & (iv < camera.height)
                if d is not None:
                    dd = np.zeros(len(p), dtype=np.float64)
                    dd[ok] = d[iv[ok], iu[ok]]
                    ok &= (dd > 0) & (z <= dd + depth_margin)
                s |= ok
            out[a:a + chunk] = s
        return out

    return seen


@torch.no_grad()
def query_volume(model, points: np.ndarray, stage: str, chunk: int = 200_000
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Raw occupancy (M,) and colour (M, 3) of world points (M, 3) in chunks (no autograd)."""
    raws, rgbs = [], []
    dev = model.device
    for a in range(0, len(points), chunk):
        p = torch.as_tensor(points[a:a + chunk], dtype=torch.float32, device=dev)
        r, c = model.query(p, stage)
        raws.append(r.float().cpu().numpy())
        rgbs.append(c.float().cpu().numpy())
    if not raws:
        return np.zeros(0, np.float32), np.zeros((0, 3), np.float32)
    return np.concatenate(raws), np.concatenate(rgbs)


def extract_mesh(model, bound: torch.Tensor | np.ndarray | Sequence, resolution_m: float,
                 seen_fn: SeenFn | None = None, poses: Sequence[np.ndarray] | None = None,
                 camera: PinholeCamera | None = None, depths: Sequence[np.ndarray] | None = None,
                 stage: str = "fine", level: float = 0.0, min_component_area: float = 0.2,
                 color: bool = True, chunk: int = 200_000) -> trimesh.Trimesh:
    """Marching cubes (scikit-image) of ``model.query(p, stage)`` raw occupancy at ``level`` over
    ``bound`` (3, 2) with a voxel of ``resolution_m`` metres.

    Culling: faces whose three vertices are all unseen are removed; "seen" is ``seen_fn`` or the
    frustums of ``poses`` + ``camera`` (with a depth test when ``depths`` is given). Connected
    components with an area below ``min_component_area`` m^2 (NICE-SLAM: 0.2) are dropped. Vertex colours
    (uint8 RGBA) come from the 'color' stage clipped to [0, 1]. An empty mesh is returned when
    there is no surface.
    """
    from skimage.measure import marching_cubes

    b = np.asarray(torch.as_tensor(bound).detach().cpu().double().numpy(), dtype=np.float64).reshape(3, 2)
    if resolution_m <= 0:
        raise ValueError(f"extract_mesh: resolution must be > 0 m, got {resolution_m}")
    n = [max(2, int(np.floor((b[i, 1] - b[i, 0]) / resolution_m + 1e-9)) + 1) for i in range(3)]
    axes = [b[i, 0] + np.arange(n[i]) * resolution_m for i in range(3)]
    # nudge the outer samples 0.1 mm inside (the model reports OUTSIDE_RAW = empty outside the bound)
    axes = [np.clip(a, b[i, 0] + 1e-4, b[i, 1] - 1e-4) for i, a in enumerate(axes)]
    gx, gy, gz = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([gx, gy, gz], -1).reshape(-1, 3)
    raw, _ = query_volume(model, pts, stage, chunk)
    vol = raw.reshape(n).astype(np.float32)
    if not (vol.min() < level < vol.max()):
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
    verts, faces, _, _ = marching_cubes(vol, level=level, spacing=(resolution_m,) * 3)
    verts = verts + b[:, 0]
    faces = faces[:, ::-1]  # normals pointing out of the occupied side
    if seen_fn is None and poses is not None:
        if camera is None:
            raise ValueError("extract_mesh: poses given without a camera")
        seen_fn = frustum_seen_fn(poses, camera, depths)
    if seen_fn is not None:
        seen = seen_fn(verts)
        faces = faces[seen[faces].any(1)]
    mesh = trimesh.Trimesh(verts, faces, process=False)
    mesh.remove_unreferenced_vertices()
    if min_component_area > 0 and len(mesh.faces):
        parts = mesh.split(only_watertight=False)
        keep = [p for p in parts if p.area >= min_component_area]
        mesh = trimesh.util.concatenate(keep) if keep else trimesh.Trimesh(
            np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
    if color and len(mesh.vertices):
        _, rgb = query_volume(model, np.asarray(mesh.vertices), "color", chunk)
        c = (np.clip(rgb, 0.0, 1.0) * 255).round().astype(np.uint8)
        mesh.visual.vertex_colors = np.concatenate([c, np.full((len(c), 1), 255, np.uint8)], 1)
    return mesh


def write_ply(mesh: trimesh.Trimesh, path: str | Path) -> Path:
    """Write a PLY (binary, with vertex colours) atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        data = mesh.export(file_type="ply")
        tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
        tmp.chmod(0o644)  # mkstemp creates 0600
    return path
