"""3-D reconstruction metrics by the NICE-SLAM protocol.

Both meshes are culled to what the ground-truth cameras saw (faces with no vertex inside any GT
frustum are removed, after subdividing long edges so that big flat triangles of a synthetic room
are culled finely; with ``eval.cull: occlusion`` a vertex must also pass a depth test against
the same mesh ray-cast from that camera, Co-SLAM's frustum+occlusion variant),
then ``mesh_samples`` points are sampled on each surface and compared with a
cKDTree: accuracy = mean rec->GT distance, completion = mean GT->rec distance, completion ratio =
% of GT points within ``completion_threshold`` of the reconstruction. Optional point-to-point ICP
(Open3D, threshold 0.1 m, identity start, on vertices) as the original does; off by default because
it can hide drift.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError
from ..geometry import PinholeCamera


def load_mesh(path: str | Path):
    """Read a triangle mesh (PLY/OBJ/...) -> ``trimesh.Trimesh``; one-line DataError when bad."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: mesh file is missing")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for bad files
        raise DataError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise DataError(f"{path}: expected a triangle mesh with faces, got none")
    return mesh


def subsample_poses(poses: np.ndarray, max_views: int) -> np.ndarray:
    """At most ``max_views`` of (K, 4, 4) poses, evenly spaced (first and last kept)."""
    poses = np.asarray(poses)
    if max_views <= 0 or len(poses) <= max_views:
        return poses
    idx = np.unique(np.round(np.linspace(0, len(poses) - 1, max_views)).astype(int))
    return poses[idx]


def frustum_visible(points: np.ndarray, poses: np.ndarray, camera: PinholeCamera,
                    max_depth: float | None = None, chunk: int = 16) -> np.ndarray:
    """(N,) bool: points (N, 3) that project inside the image of at least one c2w in poses
    (K, 4, 4) with 0 < z (<= max_depth when given). No occlusion test, as cull_mesh.py."""
    pts = np.asarray(points, dtype=np.float64)
    seen = np.zeros(len(pts), dtype=bool)
    poses = np.asarray(poses, dtype=np.float64)
    poses = poses[np.all(np.isfinite(poses.reshape(len(poses), -1)), axis=1)]
    if len(pts) == 0 or len(poses) == 0:
        return seen
    for s in range(0, len(poses), chunk):
        c2w = poses[s:s + chunk]
        R = c2w[:, :3, :3]
        t = c2w[:, :3, 3]
        # camera coords: R^T (p - t), for every pose in the chunk: (k, N, 3)
        pc = np.einsum("kji,knj->kni", R, pts[None, :, :] - t[:, None, :])
        z = pc[..., 2]
        ok = z > 1e-6
        if max_depth is not None:
            ok &= z <= max_depth
        zs = np.where(ok, z, 1.0)
        u = camera.fx * pc[..., 0] / zs + camera.cx
        v = camera.fy * pc[..., 1] / zs + camera.cy
        ok &= (u >= -0.5) & (u <= camera.width - 0.5) & (v >= -0.5) & (v <= camera.height - 0.5)
        seen |= ok.any(axis=0)
    return seen


def subdivide(mesh, max_edge: float):
    """A copy of ``mesh`` whose edges are all <= ``max_edge`` (m); colours are dropped."""
    import trimesh

    if max_edge <= 0:
        return mesh
    v, f = trimesh.remesh.subdivide_to_size(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                                            max_edge=max_edge, max_iter=12)
    return trimesh.Trimesh(v, f, process=False)


def seen_faces(fine, poses: np.ndarray, camera: PinholeCamera, *, max_depth: float | None = None,
               max_views: int = 300, occlusion_tol: float | None = None) -> np.ndarray:
    """(F,) bool over the faces of trimesh ``fine``: a face is seen when any of its vertices lies
    in some GT frustum; with ``occlusion_tol`` (m) that vertex must also be unoccluded
    (no more than ``occlusion_tol`` behind the depth the mesh itself ray-casts from that camera,
    the mesher's depth-tested ``frustum_seen_fn``, one view at a time)."""
    views = subsample_poses(poses, max_views)
    pts = np.asarray(fine.vertices)
    vis = frustum_visible(pts, views, camera, max_depth)
    if occlusion_tol is not None:
        from ..slam.mesher import frustum_seen_fn
        from .depth import MeshCaster

        caster = MeshCaster(fine.vertices, fine.faces)
        unoccluded = np.zeros(len(pts), dtype=bool)
        for c2w in views[np.all(np.isfinite(views.reshape(len(views), -1)), axis=1)]:
            depth, _ = caster.render(c2w, camera, far=max_depth or 1e9)
            unoccluded |= frustum_seen_fn([c2w], camera, [depth], depth_margin=occlusion_tol)(pts)
        vis &= unoccluded
    return vis[np.asarray(fine.faces)].any(axis=1)


def keep_faces(fine, face_seen: np.ndarray):
    """The submesh of the seen faces, or None when there is none."""
    return fine.submesh([np.nonzero(face_seen)[0]], append=True) if face_seen.any() else None


def cull_mesh(mesh, poses: np.ndarray, camera: PinholeCamera, *, max_edge: float = 0.1,
              max_depth: float | None = None, max_views: int = 300,
              occlusion_tol: float | None = None):
    """Cull ``mesh`` to what the GT cameras saw (:func:`seen_faces` after subdividing to
    ``max_edge``). Returns (culled mesh or None, the subdivided mesh, face_seen (F,) bool over the
    subdivided mesh's faces)."""
    fine = subdivide(mesh, max_edge)
    face_seen = seen_faces(fine, poses, camera, max_depth=max_depth, max_views=max_views,
                           occlusion_tol=occlusion_tol)
    return keep_faces(fine, face_seen), fine, face_seen


def sample_points(mesh, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points uniformly on the surface (area-weighted), seeded."""
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh, int(n), seed=np.random.default_rng(seed))
    return np.asarray(pts, dtype=np.float64)


def icp_align(rec_vertices: np.ndarray, gt_vertices: np.ndarray, threshold: float = 0.1) -> np.ndarray:
    """(4, 4) transform moving the reconstruction onto the GT: Open3D point-to-point ICP from the
    identity on vertices (the original's eval_recon.py)."""
    import open3d as o3d

    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(rec_vertices, dtype=np.float64)))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(gt_vertices, dtype=np.float64)))
    reg = o3d.pipelines.registration.registration_icp(
        src, dst, threshold, np.eye(4), o3d.pipelines.registration.TransformationEstimationPointToPoint())
    return np.asarray(reg.transformation, dtype=np.float64)


def point_metrics(rec_pts: np.ndarray, gt_pts: np.ndarray, threshold: float = 0.05) -> dict:
    """Accuracy / completion (m) and completion ratio (fraction) between point sets (N,3), (M,3)."""
    from scipy.spatial import cKDTree

    d_acc, _ = cKDTree(gt_pts).query(rec_pts, k=1, workers=-1)
    d_comp, _ = cKDTree(rec_pts).query(gt_pts, k=1, workers=-1)
    return {"accuracy": float(np.mean(d_acc)), "completion": float(np.mean(d_comp)),
            "completion_ratio": float(np.mean(d_comp < threshold))}


def mesh_metrics(rec, gt, *, n_samples: int = 200000, threshold: float = 0.05, seed: int = 0,
                 icp: bool = False, icp_threshold: float = 0.1) -> dict:
    """Metrics of trimesh ``rec`` against ``gt`` (both already culled). Returns ``accuracy_cm``,
    ``completion_cm``, ``completion_ratio_pct`` (< threshold), ``icp`` (bool), ``icp_transform``
    (4x4 list, identity when off) and ``n_samples``."""
    T = np.eye(4)
    if icp:
        T = icp_align(np.asarray(rec.vertices), np.asarray(gt.vertices), icp_threshold)
        rec = rec.copy()
        rec.apply_transform(T)
    rec_pts = sample_points(rec, n_samples, seed)
    gt_pts = sample_points(gt, n_samples, seed + 1)
    m = point_metrics(rec_pts, gt_pts, threshold)
    return {"accuracy_cm": 100.0 * m["accuracy"], "completion_cm": 100.0 * m["completion"],
            "completion_ratio_pct": 100.0 * m["completion_ratio"], "threshold_cm": 100.0 * threshold,
            "icp": bool(icp), "icp_transform": T.tolist(), "n_samples": int(n_samples)}
