"""The event loss on a tiny synthetic scene: minimum at the true pose, gradient steps toward it,
and the τ schedule proven with a strict SparseRGBD.

Renderer: a *differentiable stand-in of the GT scene*. The synthetic scene
(``evennicer.data.synth.build_scene``) is voxelised (2.5 cm) into a signed-distance grid (the
ray-cast distance to the GT mesh, signed by ray-parity occupancy) and a colour grid (the GT
texture colour of the closest surface point); ``query`` interpolates both trilinearly, so the
real renderer (``slam.render``) differentiates through it like through a NICE map. The test
frames are rendered by that stand-in at the GT poses and their events come from the ESIM stream
simulator (noiseless), so the loss sees the scene it renders. A fitted NICE map was not used:
a few hundred mapping iterations cost minutes on this shared CPU.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d.core as o3c
import pytest
import torch
import torch.nn.functional as F
from scipy.spatial.transform import Rotation
from torch import nn

import slam_toy
from evennicer.config import RenderingConfig, load_config
from evennicer.data import Dataset, Frame, SparseRGBD
from evennicer.events.generators import AnalyticEventGenerator
from evennicer.geometry import PinholeCamera, backproject, se3_exp
from evennicer.slam import event_loss as el
from evennicer.slam.render import render_image

# 64 x 48 with a narrower field of view than Replica's (fx 80 instead of 32) so that 2 cm and
# 1 degree move the image by about a pixel at the scene's 1.5-3 m.
CAM = PinholeCamera(48, 64, 80.0, 80.0, 31.5, 23.5)
N_FRAMES, TAU, T_TEST = 10, 5, 6


class GTStandIn(nn.Module):
    """SceneModel-like ``query(points, stage) -> (raw occupancy, rgb)`` of a synthetic scene."""

    def __init__(self, scene, bound: np.ndarray, voxel: float = 0.025, sharpness: float = 0.02):
        super().__init__()
        b = np.asarray(bound, dtype=np.float64)
        n = np.ceil((b[:, 1] - b[:, 0]) / voxel).astype(int) + 1
        axes = [b[i, 0] + voxel * np.arange(n[i]) for i in range(3)]
        X, Y, Z = np.meshgrid(*axes, indexing="ij")
        pts = np.stack([X, Y, Z], -1).reshape(-1, 3).astype(np.float32)
        q = o3c.Tensor(pts)
        dist = scene._rc.compute_distance(q).numpy()
        free = scene._rc.compute_occupancy(q).numpy() > 0.5  # inside the room box, outside objects
        sdf = np.where(free, dist, -dist)
        near = np.flatnonzero(dist < 2.5 * voxel)
        cp = scene._rc.compute_closest_points(o3c.Tensor(pts[near]))
        col = np.full((len(pts), 3), 0.5)
        col[near] = scene.surface_colour(cp["points"].numpy(),
                                         cp["primitive_ids"].numpy().astype(np.int64))
        sdf_g = torch.as_tensor(sdf.reshape(*n), dtype=torch.float32).permute(2, 1, 0)
        col_g = torch.as_tensor(col.reshape(*n, 3), dtype=torch.float32).permute(3, 2, 1, 0)
        self.register_buffer("sdf", sdf_g[None, None].contiguous())
        self.register_buffer("col", col_g[None].contiguous())
        hi = np.array([a[-1] for a in axes])
        self.register_buffer("_bound", torch.as_tensor(np.stack([b[:, 0], hi], 1),
                                                       dtype=torch.float32))
        self.sharpness = sharpness
        self.grids = {"middle": self.sdf}  # render_image reads the working dtype here

    @property
    def bound(self) -> torch.Tensor:
        return self._bound

    @property
    def device(self) -> torch.device:
        return self.sdf.device

    def query(self, points, stage="color", grids=None, autocast_bf16=False, screen=None):
        # one level, no fine residual: the renderer's middle-occupancy screen changes nothing
        lo, hi = self._bound[:, 0], self._bound[:, 1]
        g = (2 * (points - lo) / (hi - lo) - 1).reshape(1, -1, 1, 1, 3)
        sdf = F.grid_sample(self.sdf, g, align_corners=True, padding_mode="border").reshape(-1)
        rgb = F.grid_sample(self.col, g, align_corners=True, padding_mode="border").reshape(3, -1).T
        raw = (-sdf / self.sharpness).clamp(-10, 10)
        outside = ((points < lo) | (points > hi)).any(-1)
        return torch.where(outside, torch.full_like(raw, -10.0), raw), rgb


class MemDataset(Dataset):
    """Frames rendered by the stand-in at the GT poses, with ESIM stream events (the
    ``Dataset`` interface; its image pipeline is not used)."""

    def __init__(self, model, scene_depths, poses, timestamps):
        self.camera = CAM
        self.timestamps = np.asarray(timestamps)
        self.poses = np.asarray(poses)
        cfg = RenderingConfig()
        self.rgb, self.depth = [], []
        for P, d in zip(self.poses, scene_depths):
            out = render_image(model, CAM, torch.as_tensor(P, dtype=torch.float32), cfg,
                               depth=torch.as_tensor(d))
            self.rgb.append(out.rgb.clamp(0, 1).numpy().astype(np.float32))
            self.depth.append(np.asarray(d, dtype=np.float32))
        self.events = slam_toy.stream_event_counts(self.rgb, self.timestamps, CAM.height, CAM.width)
        self.event_source = lambda i: self.events[i]

    def __len__(self) -> int:
        return len(self.timestamps)

    def __getitem__(self, i: int) -> Frame:
        return Frame(i, float(self.timestamps[i]), self.rgb[i], self.depth[i],
                     self.poses[i].copy(), self.events[i])


@pytest.fixture(scope="module")
def world():
    from evennicer.data.synth import build_scene

    sc = build_scene("room0", 0, frames=N_FRAMES, width=64, height=48, speed=1.5)
    poses = sc.pose_at(sc.timestamps)
    depths = [sc.render(P, CAM, supersample=1)[1] for P in poses]
    pts = np.concatenate([backproject(CAM, d, P) for d, P in zip(depths, poses)])
    bound = np.stack([pts.min(0) - 0.25, pts.max(0) + 0.25], 1)
    model = GTStandIn(sc, bound)
    ds = MemDataset(model, depths, poses, sc.timestamps)
    return model, ds


def _term(world, mode: str = "default", **kw) -> el.EventTerm:
    """The event term of the bundled preset ``events/MODE.yaml`` with ``kw`` replaced, run
    through frames 0..T_TEST."""
    model, ds = world
    cfg = dataclasses.replace(load_config(f"events/{mode}").events, rgbd_every=TAU, scale=1.0, **kw)
    s = el.event_settings(cfg)
    sparse = SparseRGBD(ds, TAU, strict=True)
    common = dict(tau=TAU, tracking_iters=10)
    if s.loss == "sparse":
        term = el.SparseEventTerm(s, model, CAM, RenderingConfig(), sparse, torch.device("cpu"),
                                  **common)
    else:
        term = el.DenseEventTerm(s, model, CAM, RenderingConfig(), AnalyticEventGenerator(0.1),
                                 sparse, torch.device("cpu"), **common)
    # the system's order: frame 0 is not tracked; every frame ends with end_frame
    term.end_frame(sparse[0], ds.poses[0])
    for t in range(1, T_TEST + 1):
        f = sparse[t]
        term.begin_frame(f, ds.poses[t], None, sparse.is_rgbd(t))
        if t < T_TEST:
            term.end_frame(f, ds.poses[t])
    return term



def _value(term, T) -> float:
    with torch.no_grad():
        return float(term.loss(torch.as_tensor(T, dtype=torch.float32), 10**6))


@pytest.mark.parametrize("kw", [dict(mode="default", loss="dense", reference="gt"), dict(mode="paper"),
                                dict(mode="default", reference="gt", sparse_pixels=1500),
                                dict(mode="default", sparse_pixels=1500),
                                dict(mode="default", sparse_pixels=1500, render_depth="initial",
                                     prune_refresh=1)],
                         ids=["default-dense", "paper-dense", "sparse-gtref", "default-sparse-rendered-ref",
                              "default-sparse-depth-rendered-at-guess"])
def test_event_loss_lowest_at_true_pose(world, kw):
    _, ds = world
    term = _term(world, **kw)
    assert term.active and term.window.ref_index == 5
    P = ds.poses[T_TEST]
    l0 = _value(term, P)
    worse = {name: _value(term, P @ T) / l0 for name, T in slam_toy.pose_perturbations()}
    assert all(r > 1.0 for r in worse.values()), worse


def _step_error(world, kind: str, **kw) -> tuple[float, float]:
    """Error before and after one gradient step from a pose 2 cm (translation) or 1 degree
    (rotation) off, optimising only that part in se(3) increments. The step is the normalised
    negative gradient times 30 % of the error (a step that can only help if the gradient
    points toward the true pose)."""
    _, ds = world
    term = _term(world, **kw)
    P = ds.poses[T_TEST]
    off = np.eye(4)
    if kind == "t":
        off[:3, 3] = np.array([0.02, -0.01, 0.01]) * (0.02 / np.linalg.norm([0.02, -0.01, 0.01]))
        sl = slice(0, 3)
    else:
        rv = np.radians(1.0) * np.array([0.6, -0.8, 0.0])
        off[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
        sl = slice(3, 6)
    init = torch.as_tensor(P @ off, dtype=torch.float32)

    def err(x) -> float:
        T = (init @ se3_exp(x)).detach().double().numpy()
        d = np.linalg.inv(P) @ T
        if kind == "t":
            return float(np.linalg.norm(d[:3, 3]))
        return float(Rotation.from_matrix(d[:3, :3]).magnitude())

    xi = torch.zeros(6, requires_grad=True)
    before = err(xi.detach())
    term.loss(init @ se3_exp(xi), 0).backward()
    g = torch.zeros(6)
    g[sl] = xi.grad[sl]
    step = -g / g.norm() * 0.3 * before
    return before, err(step)


@pytest.mark.parametrize("kind", ["t", "r"])
def test_one_step_moves_toward_true_pose(world, kind):
    before, after = _step_error(world, kind, mode="default", loss="dense", reference="gt")
    assert after < before, (before, after)


@pytest.mark.parametrize("reference", ["gt", "render"])
def test_sparse_one_step_moves_toward_true_pose(world, reference):
    for kind in ("t", "r"):
        before, after = _step_error(world, kind, mode="default", reference=reference, sparse_pixels=1500)
        assert after < before, (kind, before, after)


def test_warped_depth_places_event_samples_at_the_hidden_depth(world):
    """render_depth 'warp' on an event-only frame: the reference frame's depth warped to the
    guess (here the true pose) gives each sparse ray the hidden GT depth of frame T_TEST, except
    the rays no reference pixel lands on (depth 0: uniform samples); the strict dataset proves
    that the hidden frame is never read."""
    _, ds = world
    term = _term(world, mode="default", sparse_pixels=1500)
    assert term.s.render_depth == "warp"
    u, v = term._su.long().numpy(), term._sv.long().numpy()
    d = term.sparse_depth.numpy()
    gt = ds.depth[T_TEST][v, u]
    seen = d > 0
    assert seen.mean() > 0.9
    assert np.median(np.abs(d[seen] - gt[seen])) < 0.01
    assert (np.abs(d[seen] - gt[seen]) < 0.05).mean() > 0.9
    dense = _term(world, mode="default", loss="dense")
    low = el.nearest_pixel_values(ds.depth[T_TEST], CAM, dense.h, dense.w)
    ok = dense.depth_low.numpy() > 0
    assert ok.mean() > 0.9 and np.median(np.abs(dense.depth_low.numpy()[ok] - low[ok])) < 0.01


def test_sparse_loss_reuses_the_pruning_pass_between_refreshes(world):
    """prune_refresh 4 (the default): iteration 0 runs the renderer's pruning pass (two queries),
    iterations 1-3 reuse it (one query) with the same value at the same pose, iteration 4 runs a
    new one; a gradient-free evaluation queries every sample once."""
    model, ds = world
    term = _term(world, mode="default", sparse_pixels=1500)
    assert term.s.prune_refresh == 4
    calls = []
    query = model.query
    model.query = lambda p, *a, **k: (calls.append(len(p)), query(p, *a, **k))[1]
    try:
        P = torch.as_tensor(ds.poses[T_TEST], dtype=torch.float32).requires_grad_()
        vals, counts = [], []
        for it in range(5):
            calls.clear()
            vals.append(float(term.loss(P, it).detach()))
            counts.append(len(calls))
        calls.clear()
        with torch.no_grad():
            term.loss(P.detach(), 8)
    finally:
        del model.query
    assert counts == [2, 1, 1, 1, 2] and len(calls) == 1
    assert all(v == vals[0] for v in vals)


def test_schedule_no_rgbd_read_on_event_only_frames(world):
    """Honest modes never touch the RGB-D of a non-τ frame: SparseRGBD(strict=True) raises
    on any such read, and the default-mode term runs frames 1..8 without it."""
    _, ds = world
    sparse = SparseRGBD(ds, TAU, strict=True)
    with pytest.raises(AssertionError):
        sparse.rgbd(3)
    assert _term(world, mode="default").active  # the sparse loss
    term = _term(world, mode="default", loss="dense")
    assert term.active
    assert term.depth_low is not None  # placed from the reference depth warped to the guess
    # the faithful mode's GT-depth leak reads the hidden frame through the inner dataset only
    f = _term(world, mode="faithful")
    assert f.active and f.depth_low is not None


def test_system_run_never_reads_hidden_rgbd(world):
    """A whole EvenNICER run (tiny sizes) on a SparseRGBD(strict=True) dataset: the mapper, the
    tracker and the event term only see RGB-D on frames t % τ == 0 (a read elsewhere raises)."""
    from evennicer.config.loader import load_config
    from evennicer.slam.system import SLAM

    model, ds = world
    b = model.bound.numpy().round(3).tolist()
    cfg = load_config("synthetic/tiny", ["events.enabled=true", f"events.rgbd_every={TAU}",
                                         f"mapping.every_frame={TAU}", "events.scale=0.5",
                                         f"grid.bound={b}", "output.mesh=false", "device=cpu",
                                         "data.num_frames=7"])
    reads: list[int] = []

    class Spy(MemDataset):
        def __init__(self, inner):
            self.__dict__.update(inner.__dict__)

        def __getitem__(self, i):
            reads.append(i)
            return MemDataset.__getitem__(self, i)

    spy = Spy(ds)
    spy.timestamps = ds.timestamps[:7]
    slam = SLAM(cfg, spy, torch.device("cpu"), strict_rgbd=True)
    assert slam.terms and isinstance(slam.terms[0], el.SparseEventTerm)
    out = slam.run()
    assert out["status"] == "completed" and out["frames_processed"] == 7
    assert slam.terms[0].window.ref_index == 5
    assert set(range(7)) <= set(reads)


def test_event_odometry_guess_corrects_a_wrong_rotation(world):
    """The initial guess with ``odometry: rotation`` on the event-only frame T_TEST: from the true pose
    turned by 3 degrees, event odometry against RGB-D frame 5 (its image, depth and pose) brings
    the rotation back to well under a degree; the translation is RGB-D frame 5's (held, not
    the guess's). ``odometry: none`` returns the guess unchanged."""
    _, ds = world
    term = _term(world, mode="default", sparse_pixels=200, odometry="rotation")
    true = ds.poses[T_TEST]
    off = true.copy()
    off[:3, :3] = true[:3, :3] @ Rotation.from_rotvec(np.radians([1.5, -2.5, 0.5])).as_matrix()
    est = term.initial_guess(SparseRGBD(ds, TAU, strict=True)[T_TEST], off, None)

    def rot_err(a):
        return np.degrees(Rotation.from_matrix(a[:3, :3].T @ true[:3, :3]).magnitude())

    assert rot_err(off) > 2.9 and rot_err(est) < 0.7
    p5 = ds.poses[TAU][:3, 3]
    assert np.linalg.norm(off[:3, 3] - p5) > 1e-3
    np.testing.assert_allclose(est[:3, 3], p5, atol=1e-9)
    plain = _term(world, mode="default", sparse_pixels=200)
    assert plain.s.odometry == "none"
    np.testing.assert_array_equal(plain.initial_guess(SparseRGBD(ds, TAU, strict=True)[T_TEST],
                                                      off, None), off)
