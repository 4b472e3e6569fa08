"""Mesher on analytic occupancy fields: radius, culling, colours, small components, PLY."""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from evennicer.geometry import PinholeCamera
from evennicer.slam.mesher import extract_mesh, frustum_seen_fn, write_ply


class Spheres:
    """Occupancy raw = r - |p - c| (positive inside) for a list of spheres; colour = red/green by x."""

    def __init__(self, spheres, bound):
        self.spheres = spheres
        self.bound = torch.tensor(bound, dtype=torch.float32)
        self.device = torch.device("cpu")

    def query(self, p, stage="fine"):
        raw = torch.full((p.shape[0],), -10.0)
        for c, r in self.spheres:
            raw = torch.maximum(raw, r - (p - torch.tensor(c)).norm(dim=-1))
        rgb = torch.stack([(p[:, 0] > 0).float(), (p[:, 0] <= 0).float(), torch.full_like(p[:, 0], 2.0)], -1)
        return raw, rgb


def test_sphere_radius_orientation_and_colour(tmp_path):
    model = Spheres([((0.1, -0.05, 0.0), 0.5)], [[-1, 1], [-1, 1], [-1, 1]])
    mesh = extract_mesh(model, model.bound, 0.04, min_component_area=0.0)
    assert len(mesh.faces) > 500
    r = np.linalg.norm(mesh.vertices - np.array([0.1, -0.05, 0.0]), axis=1)
    assert abs(r.mean() - 0.5) < 0.005 and r.std() < 0.01
    assert mesh.volume > 0  # outward normals
    assert abs(mesh.volume - 4 / 3 * np.pi * 0.5 ** 3) < 0.02
    c = np.asarray(mesh.visual.vertex_colors)
    right = mesh.vertices[:, 0] > 0.05
    assert np.all(c[right, 0] == 255) and np.all(c[right, 1] == 0) and np.all(c[:, 2] == 255)  # clipped
    p = write_ply(mesh, tmp_path / "m.ply")
    back = trimesh.load(p, process=False)
    assert len(back.faces) == len(mesh.faces)
    assert not list(tmp_path.glob(".m.ply*"))


def test_small_components_removed_and_empty_volume():
    model = Spheres([((-0.4, 0, 0), 0.3), ((0.5, 0.5, 0.5), 0.08)], [[-1, 1], [-1, 1], [-1, 1]])
    both = extract_mesh(model, model.bound, 0.03, min_component_area=0.0, color=False)
    big = extract_mesh(model, model.bound, 0.03, min_component_area=0.2, color=False)
    assert len(both.split(only_watertight=False)) == 2
    assert len(big.split(only_watertight=False)) == 1
    assert big.vertices[:, 0].max() < 0.0
    empty = extract_mesh(Spheres([], [[-1, 1], [-1, 1], [-1, 1]]), [[-1, 1], [-1, 1], [-1, 1]], 0.1)
    assert len(empty.faces) == 0


def _sphere_depth(cam, dist, r):
    """z-depth (H, W) of a sphere of radius r centred at distance ``dist`` on the optical axis."""
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    d = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, float)], -1)
    a = (d * d).sum(-1)
    b = -2 * dist * d[..., 2]
    disc = b * b - 4 * a * (dist * dist - r * r)
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where(disc > 0, t, 0.0).astype(np.float32)


def test_culling_to_camera_frustum_and_depth():
    model = Spheres([((0, 0, 0), 0.5)], [[-1, 1], [-1, 1], [-1, 1]])
    cam = PinholeCamera(48, 64, 40.0, 40.0, 31.5, 23.5)
    c2w = np.eye(4)
    c2w[:3, 3] = [0.0, 0.0, -2.0]  # looking +z at the sphere
    c2w_away = np.eye(4)
    c2w_away[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # looking -z, from z = -2
    c2w_away[:3, 3] = [0.0, 0.0, -2.0]
    full = extract_mesh(model, model.bound, 0.05, min_component_area=0.0, color=False)
    seen = extract_mesh(model, model.bound, 0.05, poses=[c2w], camera=cam, min_component_area=0.0,
                        color=False)
    none = extract_mesh(model, model.bound, 0.05, poses=[c2w_away], camera=cam, min_component_area=0.0,
                        color=False)
    assert len(none.faces) == 0
    assert len(seen.faces) == len(full.faces)  # the whole sphere is inside the frustum
    # with a depth map of the front surface, the back half is hidden
    depth = _sphere_depth(cam, 2.0, 0.5)
    front = extract_mesh(model, model.bound, 0.05, poses=[c2w], camera=cam, depths=[depth],
                         min_component_area=0.0, color=False)
    assert 0.3 * len(full.faces) < len(front.faces) < 0.7 * len(full.faces)
    assert front.vertices[:, 2].max() < 0.1
    fn = frustum_seen_fn([c2w], cam)
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -3.0], [5.0, 0.0, -1.9]])
    assert fn(pts).tolist() == [True, False, False]
