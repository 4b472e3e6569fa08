import numpy as np
import pytest
import torch

import slam_toy
from evennicer.config import load_config
from evennicer.geometry import PinholeCamera
from evennicer.slam.keyframes import CURRENT, Keyframe, build_window, keyframe_due, select_keyframes
from evennicer.slam.mapper import (
    Mapper,
    ba_active,
    frustum_mask,
    geometry_decoder_lrs,
    init_online_geometry,
    stage_lrs,
    stage_schedule,
)

CPU = torch.device("cpu")


def small_cfg(*extra):
    return load_config(None, ["rendering.n_samples=12", "rendering.n_surface=6", "mapping.pixels=96",
                              "decoders.fourier_scale=3", *extra])


@pytest.mark.parametrize("n, counts", [(60, (25, 12, 23)), (1500, (601, 300, 599))])
def test_stage_schedule_counts(n, counts):
    s = stage_schedule(n, 0.4, 0.6)
    assert (s.count("middle"), s.count("fine"), s.count("color")) == counts
    assert s == sorted(s, key=["middle", "fine", "color"].index)  # stages in order


def test_refinement_schedule_is_one_middle_then_color():
    s = stage_schedule(60, 0.0, 0.0)
    assert s[0] == "middle" and s[1:] == ["color"] * 59


def test_lr_table():
    cfg = small_cfg().mapping
    assert stage_lrs("middle", cfg, 1.0) == {"middle": 0.1, "fine": 0.0, "color": 0.0, "color_decoder": 0.0}
    assert stage_lrs("fine", cfg, 1.0) == {"middle": 0.005, "fine": 0.005, "color": 0.0,
                                          "color_decoder": 0.0}
    assert stage_lrs("color", cfg, 1.0) == {"middle": 0.005, "fine": 0.005, "color": 0.005,
                                           "color_decoder": 0.005}
    assert stage_lrs("middle", cfg, 5.0)["middle"] == pytest.approx(0.5)
    g = geometry_decoder_lrs("middle", 0.003, 5.0, True)
    assert g == {"middle_decoder": pytest.approx(0.015), "fine_decoder": 0.0}
    assert geometry_decoder_lrs("fine", 0.003, 1.0, True) == {"middle_decoder": 0.0, "fine_decoder": 0.003}
    assert geometry_decoder_lrs("color", 0.003, 1.0, False) == {"middle_decoder": 0.0, "fine_decoder": 0.0}


def test_frustum_mask_on_a_toy_scene():
    cam = PinholeCamera(48, 64, 48.0, 48.0, 31.5, 23.5)
    c2w = np.eye(4)
    depth = np.full((48, 64), 2.0, np.float32)
    depth[:, :8] = 0.0  # a hole: replaced by the maximum depth
    pts = np.array([
        [0.0, 0.0, 1.0],    # in front of the wall: kept
        [0.0, 0.0, 2.4],    # behind the wall, within 0.5 m: kept
        [0.0, 0.0, 3.0],    # far behind the wall: dropped
        [0.0, 0.0, -1.0],   # behind the camera: dropped
        [0.0, 0.0, -0.3],   # behind, but within 0.5 m of the camera: kept
        [10.0, 0.0, 1.0],   # outside the image: dropped
        [-1.4, 0.0, 2.3],   # in the hole's columns (u ~ 2.3): D = max = 2, so 2.3 <= 2.5 kept
    ])
    m = frustum_mask(pts, cam, c2w, depth)
    assert m.tolist() == [True, True, False, False, True, False, True]
    # moving the camera moves the frustum
    c2w2 = np.eye(4)
    c2w2[:3, 3] = [0, 0, 2.0]
    assert frustum_mask(pts, cam, c2w2, depth).tolist()[:3] == [False, True, True]


def test_keyframe_schedule():
    kfs = []
    for t in range(0, 201, 5):  # mapped every 5 frames
        if keyframe_due(t, kfs, 50):
            kfs.append(Keyframe(t, None, None, np.eye(4)))
    assert [k.index for k in kfs] == [0, 50, 100, 150, 200]
    kfs = []
    for t in range(0, 40, 3):  # keyframe_every not a multiple of the mapping gap
        if keyframe_due(t, kfs, 10):
            kfs.append(Keyframe(t, None, None, np.eye(4)))
    assert [k.index for k in kfs] == [0, 12, 21, 30]


def _kf(i, c2w):
    return Keyframe(i, np.zeros((48, 64, 3), np.float32), np.full((48, 64), 2.0, np.float32), c2w)


def test_window_selection_by_overlap():
    cam = slam_toy.CAMERA
    depth = np.full((48, 64), 2.0, np.float32)
    same = np.eye(4)
    away = np.eye(4)
    away[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # looking the other way
    kfs = [_kf(0, away), _kf(1, same), _kf(2, away), _kf(3, same), _kf(4, same), _kf(5, same)]
    rng = np.random.default_rng(0)
    for method in ("overlap", "overlap_topk"):
        sel = select_keyframes(kfs, 3, method, depth, np.eye(4), cam, rng)
        assert len(sel) == 3 and 0 not in sel and 2 not in sel
    sel = select_keyframes(kfs, 10, "global", depth, np.eye(4), cam, rng)
    assert sel == [0, 1, 2, 3, 4, 5]
    win = build_window(kfs, 5, "overlap", depth, np.eye(4), cam, rng)
    assert len(win) == 5 and win[-2:] == [5, CURRENT] and 5 not in win[:-2]
    assert build_window([], 5, "overlap", depth, np.eye(4), cam, rng) == [CURRENT]


def _model(cfg, ds):
    from evennicer.slam.model import SceneModel
    from evennicer.slam.model.grids import scene_bound

    m = SceneModel(cfg.grid, cfg.decoders, scene_bound(cfg.grid, ds.bound), CPU)
    init_online_geometry(m)
    return m


@pytest.mark.parametrize("n_kf, moved", [(4, False), (5, True)])
def test_bundle_adjustment_switches_on_after_four_keyframes(n_kf, moved):
    cfg = small_cfg("mapping.iters=4", "mapping.frustum_selection=false")
    assert ba_active(cfg.mapping, n_kf) == moved
    ds = slam_toy.ToyDataset(n_kf + 1)
    model = _model(cfg, ds)
    frames = [ds[i] for i in range(n_kf + 1)]
    kfs = [Keyframe(i, f.rgb, f.depth, f.c2w.copy()) for i, f in enumerate(frames[:-1])]
    before = [k.est_c2w.copy() for k in kfs]
    mp = Mapper(cfg.mapping, cfg.decoders, cfg.rendering, ds.camera, CPU)
    cur = frames[-1]
    new = mp.map_frame(model, cur.rgb, cur.depth, cur.c2w, kfs)
    changed = [not np.allclose(k.est_c2w, b) for k, b in zip(kfs, before)]
    assert not changed[0]  # the oldest keyframe is never moved
    assert any(changed) == moved
    assert (not np.allclose(new, cur.c2w)) == moved


def test_frustum_selection_leaves_unseen_grid_nodes_untouched():
    cfg = small_cfg("mapping.iters=3")
    ds = slam_toy.ToyDataset(1)
    model = _model(cfg, ds)
    before = {n: model.grids[n].detach().clone() for n in ("middle", "fine", "color")}
    f = ds[0]
    mp = Mapper(cfg.mapping, cfg.decoders, cfg.rendering, ds.camera, CPU)
    masks = mp._frustum_masks(model, f.c2w, f.depth)
    mp.map_frame(model, f.rgb, f.depth, f.c2w, [_kf(0, f.c2w)])
    for n in ("middle", "fine"):
        diff = (model.grids[n].detach() - before[n]).abs().sum(-1)
        outside = torch.ones(diff.numel(), dtype=torch.bool)
        outside[masks[n]] = False
        outside = outside.reshape(diff.shape)
        assert bool(outside.any()) and float(diff[outside].max()) == 0.0
        assert float(diff[~outside].max()) > 0.0


def test_row_adam_equals_dense_adam_on_masked_gradients():
    """The frustum-selected grid update: Adam on the selected rows gives the same bits as
    torch's dense Adam with the gradient zeroed outside them, and leaves the rest untouched."""
    from evennicer.slam.mapper import RowAdam

    gen = torch.Generator().manual_seed(0)
    g0 = torch.randn(3, 4, 5, 6, generator=gen)
    mask = torch.rand(3, 4, 5, generator=gen) > 0.6
    idx = torch.as_tensor(np.flatnonzero(mask.numpy().reshape(-1)))
    dense = g0.clone().requires_grad_(True)
    rows = g0.clone().requires_grad_(True)
    opt = torch.optim.Adam([{"params": [dense], "lr": 0.0}])
    ra = RowAdam(rows, idx)
    for k, lr in enumerate([0.1, 0.1, 0.0, 0.05, 0.05]):
        grad = torch.randn(g0.shape, generator=gen) * (k + 1)
        opt.param_groups[0]["lr"] = lr
        dense.grad = grad * mask[..., None]
        rows.grad = grad.clone()  # RowAdam reads only the selected rows
        opt.step()
        ra.step(lr)
    assert torch.equal(dense.detach(), rows.detach())
    assert torch.equal(rows.detach()[~mask], g0[~mask]) and not torch.equal(rows.detach(), g0)


def test_first_mapping_call_lowers_the_depth_error():
    from evennicer.slam.model import SceneModel
    from evennicer.slam.model.grids import scene_bound
    from evennicer.slam.model.scene import BUNDLED_WEIGHTS
    from evennicer.slam.render import render_image

    if not BUNDLED_WEIGHTS.is_file():
        pytest.skip("no bundled pretrained decoders")
    # the CPU presets' decoders (online-learned ones from scratch need far more iterations)
    cfg = small_cfg("mapping.iters_first=60", "decoders.geometry=pretrained", "decoders.fourier_scale=5")
    ds = slam_toy.ToyDataset(1)
    model = SceneModel(cfg.grid, cfg.decoders, scene_bound(cfg.grid, ds.bound), CPU)
    f = ds[0]

    def depth_err():
        out = render_image(model, ds.camera, f.c2w, cfg.rendering, depth=f.depth, scale=0.25)
        return float(np.abs(out.depth.numpy() - f.depth[2::4, 2::4]).mean())

    e0 = depth_err()
    mp = Mapper(cfg.mapping, cfg.decoders, cfg.rendering, ds.camera, CPU)
    mp.map_frame(model, f.rgb, f.depth, f.c2w, [], first=True)
    assert mp.calls == 1
    assert depth_err() < 0.8 * e0


def test_occupancy_loss_is_lowest_at_the_soft_target_profile():
    from evennicer.slam.losses import occupancy_loss

    tau = 0.02
    z = torch.linspace(1.8, 2.2, 41, dtype=torch.float64).expand(3, -1).clone()
    d = torch.tensor([2.0, 2.0, 0.0], dtype=torch.float64)  # the D = 0 ray is ignored
    exact = ((z - 2.0) / (10 * tau)).requires_grad_(True)  # sigmoid(10 raw) = target exactly
    loss = occupancy_loss(exact, z, d, tau)
    loss.backward()
    inside = z[0] < 2.0 + 0.1
    assert exact.grad[:2][:, inside].abs().max() < 1e-12  # a minimum in every used sample
    assert exact.grad[2].abs().max() == 0 and exact.grad[:2][:, ~inside].abs().max() == 0
    step = torch.where(z > 2.0, 1.0, -1.0)  # a step narrower than the samples costs more
    assert float(occupancy_loss(step, z, d, tau)) > float(loss.detach()) + 0.1
    shifted = (z - 2.05) / (10 * tau)  # so does a surface 5 cm behind the measured one
    assert float(occupancy_loss(shifted, z, d, tau)) > float(loss.detach()) + 0.1
