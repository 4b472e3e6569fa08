"""Depth L1 (NICE-SLAM's protocol) on random virtual views of the GT and reconstructed meshes, headless.

The original renders with Open3D's Visualizer (needs an OpenGL window); here both meshes are ray
cast with Open3D's ``RaycastingScene``. View sampler as the original: camera centres uniform in the
GT mesh's box with extents scaled (0.7 horizontally, 0.3 vertically) and raised 0.4 m along the
up axis, each looking at a random target in +-10 000 m. The up axis is estimated from the GT
cameras (OpenCV: camera y points down), because our scenes and Replica differ in it. A view is
redrawn when more than ``unseen_max`` of its pixels hit GT surface that no GT camera saw (the
original rejects any view into which an unseen point projects, without occlusion test, which is
far stricter). Depth is z-depth, 0 where nothing is hit or beyond ``far`` (20 m); the L1 is the
mean over all pixels, zeros included, then over views.
"""

from __future__ import annotations

import numpy as np

from ..geometry import PinholeCamera


def view_camera(size: int) -> PinholeCamera:
    """The original's 500x500, f = 300, c = 249.5 camera scaled to ``size`` x ``size``."""
    f = 300.0 * size / 500.0
    c = (size - 1) / 2.0
    return PinholeCamera(size, size, f, f, c, c)


def estimate_up(poses: np.ndarray) -> np.ndarray:
    """(3,) world up direction from c2w poses (K, 4, 4): minus the mean camera y axis, snapped
    to the nearest world axis (rooms are axis-aligned)."""
    down = np.asarray(poses)[:, :3, 1].mean(axis=0)
    up = -down
    k = int(np.argmax(np.abs(up)))
    out = np.zeros(3)
    out[k] = np.sign(up[k]) if up[k] != 0 else 1.0
    return out


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """OpenCV c2w (4, 4) at ``eye`` looking at ``target``, image y along -up."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    down = -np.asarray(up, float)
    x = np.cross(down, z)
    if np.linalg.norm(x) < 1e-8:  # looking straight up/down: any right vector
        x = np.cross([1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


class MeshCaster:
    """A triangle mesh in an Open3D RaycastingScene; ``render(c2w, camera)`` -> z-depth and face ids."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.empty = len(faces) == 0
        if not self.empty:
            self.scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, dtype=np.float32)),
                                     o3d.core.Tensor(np.asarray(faces, dtype=np.uint32)))
        self._dirs: dict = {}

    def _cam_dirs(self, cam: PinholeCamera) -> np.ndarray:
        key = (cam.height, cam.width, cam.fx, cam.fy, cam.cx, cam.cy)
        if key not in self._dirs:
            v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
            self._dirs[key] = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy,
                                        np.ones_like(u)], -1).reshape(-1, 3)
        return self._dirs[key]

    def render(self, c2w: np.ndarray, cam: PinholeCamera, far: float = 20.0
               ) -> tuple[np.ndarray, np.ndarray]:
        """-> depth (H, W) float32 (0 = no hit or beyond far), face id (H, W) int64 (-1 = none)."""
        h, w = cam.height, cam.width
        if self.empty:
            return np.zeros((h, w), np.float32), np.full((h, w), -1, np.int64)
        d = self._cam_dirs(cam) @ np.asarray(c2w)[:3, :3].T  # camera z = 1: t_hit is z-depth
        o = np.broadcast_to(np.asarray(c2w)[:3, 3], d.shape)
        rays = self._o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32))
        ans = self.scene.cast_rays(rays)
        t = ans["t_hit"].numpy().reshape(h, w)
        ids = ans["primitive_ids"].numpy().astype(np.int64).reshape(h, w)
        hit = np.isfinite(t) & (t <= far)
        depth = np.where(hit, t, 0.0).astype(np.float32)
        ids = np.where(hit, ids, -1)
        return depth, ids


def sample_views(full_gt: MeshCaster, face_seen: np.ndarray, box_min: np.ndarray, box_max: np.ndarray,
                 up: np.ndarray, n_views: int, cam: PinholeCamera, rng: np.random.Generator, *,
                 horizontal_scale: float = 0.7, vertical_scale: float = 0.3, up_shift: float = 0.4,
                 unseen_max: float = 0.01, max_tries: int = 20, far: float = 20.0,
                 check_size: int = 48) -> tuple[list[np.ndarray], int]:
    """Up to ``n_views`` c2w (4, 4) accepted views and the number of draws made.

    ``full_gt`` is the whole (subdivided) GT mesh and ``face_seen`` (F,) marks its faces some GT
    camera saw; a view whose pixels hit unseen faces in more than ``unseen_max`` of the image is
    redrawn, at most ``max_tries * n_views`` draws in all. The check casts a coarser image of
    ``check_size`` px per side (same field of view), which is what makes many draws affordable."""
    box_min, box_max = np.asarray(box_min, float), np.asarray(box_max, float)
    centre = (box_min + box_max) / 2
    ext = box_max - box_min
    k = int(np.argmax(np.abs(up)))
    scale = np.full(3, horizontal_scale)
    scale[k] = vertical_scale
    centre = centre + up_shift * np.asarray(up, float)
    lo, hi = centre - ext * scale / 2, centre + ext * scale / 2
    views: list[np.ndarray] = []
    draws = 0
    unseen = ~np.asarray(face_seen, bool)
    check_cam = cam.scaled(min(check_size, cam.height), min(check_size, cam.width))
    while len(views) < n_views and draws < max_tries * max(n_views, 1):
        draws += 1
        eye = rng.uniform(lo, hi)
        target = rng.uniform(-10000.0, 10000.0, size=3)
        c2w = look_at(eye, target, up)
        if unseen.any():
            _, ids = full_gt.render(c2w, check_cam, far)
            hit = ids >= 0
            bad = np.zeros_like(hit)
            bad[hit] = unseen[ids[hit]]
            if bad.mean() > unseen_max:
                continue
        views.append(c2w)
    return views, draws


def depth_l1(gt: MeshCaster, rec: MeshCaster, views: list[np.ndarray], cam: PinholeCamera,
             far: float = 20.0) -> tuple[float, np.ndarray]:
    """Mean over views of the per-view mean |D_gt - D_rec| (m), zeros included; and (V,) per view."""
    per = []
    for c2w in views:
        dg, _ = gt.render(c2w, cam, far)
        dr, _ = rec.render(c2w, cam, far)
        per.append(float(np.mean(np.abs(dg.astype(np.float64) - dr))))
    per_a = np.asarray(per)
    return (float(per_a.mean()) if len(per_a) else float("nan")), per_a
