import numpy as np
import pytest
import torch

import slam_toy
from evennicer.config import load_config
from evennicer.slam.losses import tracking_loss
from evennicer.slam.tracker import (
    LostDetector,
    PoseParam,
    Tracker,
    TrackerTerm,
    TrackResult,
    mean_pose,
    sample_pixels,
)

CPU = torch.device("cpu")


def cfg_for(*extra):
    return load_config(None, ["rendering.n_samples=16", "rendering.n_surface=8",
                              "tracking.ignore_edge_w=4", "tracking.ignore_edge_h=4", *extra])


class QuadraticTerm(TrackerTerm):
    """A toy extra term: |t - target|^2 on the translation; records every pose it is given."""

    def __init__(self, target):
        self.target = torch.tensor(target, dtype=torch.float32)
        self.seen = []

    def begin_frame(self, frame, init_c2w, ref, rgbd, n_iters):
        pass

    def loss(self, c2w, iteration):
        val = ((c2w[:3, 3] - self.target) ** 2).sum()
        self.seen.append((c2w[:3, 3].detach().clone().numpy(), float(val.detach())))
        return val


def test_pose_param_starts_at_init():
    init = slam_toy.trajectory(5)[4]
    p = PoseParam(init, CPU)
    np.testing.assert_allclose(p.matrix(p.snapshot()), init, atol=1e-6)


def test_sample_pixels_respect_the_edge_margin():
    g = torch.Generator().manual_seed(0)
    u, v = sample_pixels(48, 64, 5000, 10, 12, g)
    assert int(u.min()) >= 12 and int(u.max()) < 64 - 12
    assert int(v.min()) >= 10 and int(v.max()) < 48 - 10
    g2 = torch.Generator().manual_seed(0)
    u2, _ = sample_pixels(48, 64, 5000, 10, 12, g2)
    assert torch.equal(u, u2)  # seeded


@pytest.mark.parametrize("mode", ["pre_step", "post_step", "average"])
def test_best_pose_selection_on_a_toy_loss(mode):
    cfg = cfg_for(f"tracking.best_pose={mode}", "tracking.const_speed=false")
    tr = Tracker(cfg.tracking, cfg.rendering, slam_toy.CAMERA, CPU)
    init = np.eye(4)
    init[:3, 3] = [0.004, 0.0, 0.0]
    term = QuadraticTerm([0.0, 0.0, 0.0])
    # a large lr makes Adam overshoot and oscillate, so "best" matters
    res = tr.track(None, None, None, init, [term], iters=6, lr=0.003)
    ts = np.array([s[0] for s in term.seen])
    ls = np.array([s[1] for s in term.seen])
    if mode == "pre_step":
        # 6 pre-step evaluations + 1 after the last step; the kept pose is the argmin of all
        assert len(ls) == 7
        k = int(np.argmin(ls))
        np.testing.assert_allclose(res.c2w[:3, 3], ts[k], atol=1e-7)
        assert res.loss == pytest.approx(ls[k], rel=1e-5)
    elif mode == "average":
        # 6 pre-step evaluations + 1 after the last step + 1 at the mean of the pre-step poses
        # of iterations 3-5 and the final pose, which is the pose kept
        assert len(ls) == 8
        np.testing.assert_allclose(ts[7], ts[3:7].mean(0), atol=1e-7)
        np.testing.assert_allclose(res.c2w[:3, 3], ts[7], atol=1e-7)
        assert res.loss == pytest.approx(ls[7], rel=1e-5)
        assert ls[7] < ls[3:7].max()
    else:
        # the original: loss of the pre-step tensor, tensor kept after its step (off-by-one)
        assert len(ls) == 6
        k = int(np.argmin(ls))
        assert k < 5, "the toy must make the post-step tensor differ from the best one"
        np.testing.assert_allclose(res.c2w[:3, 3], ts[k + 1], atol=1e-7)
        assert ls[k + 1] > ls[k]


def test_mean_pose_of_poses_about_a_pose_is_that_pose():
    """Rotations of +-a about two axes around R0 and translations +-d around t0 average to
    (R0, t0), with any quaternion given as q or -q."""
    from scipy.spatial.transform import Rotation

    from evennicer.geometry.poses import c2w_to_tensor

    R0 = Rotation.from_euler("xyz", [0.3, -0.2, 1.1])
    t0 = np.array([0.5, -1.0, 2.0])
    snaps = []
    for k, (axis, sign) in enumerate([(0, 1), (0, -1), (2, 1), (2, -1)]):
        d = np.zeros(3)
        d[axis] = sign * 0.01
        T = np.eye(4)
        T[:3, :3] = (R0 * Rotation.from_rotvec(d)).as_matrix()
        T[:3, 3] = t0 + d
        v = c2w_to_tensor(torch.as_tensor(T, dtype=torch.float32))
        snaps.append((v[:4] * (-1) ** k, v[4:]))
    rot, trans = mean_pose(snaps)
    assert rot.shape == (4,) and trans.shape == (3,)
    R = PoseParam(np.eye(4), CPU).c2w(rot, trans).detach().numpy()
    np.testing.assert_allclose(R[:3, :3], R0.as_matrix(), atol=1e-4)
    np.testing.assert_allclose(R[:3, 3], t0, atol=1e-6)


def test_translation_lr_factor_scales_only_the_translation():
    """trans_lr_factor 0 keeps the guess's translation (rotation still optimised); 0.5 moves
    it by about half of what factor 1 moves it (Adam's first steps are lr-sized)."""
    cfg = cfg_for("tracking.const_speed=false")
    tr = Tracker(cfg.tracking, cfg.rendering, slam_toy.CAMERA, CPU)
    init = np.eye(4)
    init[:3, 3] = [0.05, -0.03, 0.02]

    class RotTransTerm(QuadraticTerm):
        def loss(self, c2w, iteration):  # pulls the translation to 0 and the rotation away
            return super().loss(c2w, iteration) + ((c2w[:3, :3] - torch.eye(3)) ** 2).sum() \
                - 0.1 * c2w[0, 1]

    moved = {}
    for f in (0.0, 0.5, 1.0):
        res = tr.track(None, None, None, init, [RotTransTerm([0, 0, 0])], iters=4, lr=0.002,
                       trans_lr_factor=f)
        moved[f] = np.linalg.norm(res.c2w[:3, 3] - init[:3, 3])
        assert not np.allclose(res.c2w[:3, :3], init[:3, :3], atol=1e-5)
    assert moved[0.0] < 1e-6  # float32 round trip; se(3): init @ exp([0, w]) keeps it too
    assert 0.3 * moved[1.0] < moved[0.5] < 0.7 * moved[1.0]


def test_event_only_frame_without_terms_returns_the_guess():
    cfg = cfg_for()
    tr = Tracker(cfg.tracking, cfg.rendering, slam_toy.CAMERA, CPU)
    init = slam_toy.trajectory(3)[2]
    res = tr.track(None, None, None, init, [])
    np.testing.assert_array_equal(res.c2w, init)
    assert res.ok and res.iters == 0


def test_non_finite_loss_skips_the_step_not_the_run():
    """A non-finite loss is a bug report (a note naming the term), its step is skipped and the
    other iterations still optimise; the run goes on."""
    class NaNOnOddTerm(QuadraticTerm):
        def loss(self, c2w, iteration):
            v = super().loss(c2w, iteration)
            return v * float("nan") if iteration % 2 == 1 else v

    cfg = cfg_for()
    tr = Tracker(cfg.tracking, cfg.rendering, slam_toy.CAMERA, CPU)
    init = np.eye(4)
    res = tr.track(None, None, None, init, [NaNOnOddTerm([0.05, 0, 0])], iters=20, lr=0.01)
    assert res.ok and res.skipped == 10
    assert res.notes and "extra-term loss non-finite in 10 of 20" in res.notes[0]
    assert np.isfinite(res.c2w).all() and res.c2w[0, 3] > 0.01  # the finite steps moved it


def test_rgbd_frame_without_usable_rays_keeps_the_guess():
    """Every ray outside the bound (or without valid depth): no NaN, the guess is kept and the
    frame counts as a bad RGB-D frame for the lost detector, not an instant loss."""
    cfg = cfg_for("tracking.lost_patience=2")
    tr = Tracker(cfg.tracking, cfg.rendering, slam_toy.CAMERA, CPU)
    model = slam_toy.AnalyticScene()
    h, w = slam_toy.CAMERA.height, slam_toy.CAMERA.width
    rgb = np.zeros((h, w, 3), np.float32)
    depth = np.zeros((h, w), np.float32)  # all holes
    init = np.eye(4)
    res = tr.track(model, rgb, depth, init, [], iters=3)
    assert res.ok and res.n_rays == 0 and not np.isfinite(res.loss)
    np.testing.assert_array_equal(res.c2w, init)
    assert any("no ray with valid depth" in n for n in res.notes)
    det = LostDetector(cfg.tracking)
    assert det.check(res, init, True) is None
    assert "no ray with valid depth" in det.check(res, init, True)


def test_lost_detector_nan_jump_and_depth_residual():
    cfg = cfg_for("tracking.lost_max_jump=0.2", "tracking.lost_depth_residual=0.1",
                  "tracking.lost_patience=2")
    det = LostDetector(cfg.tracking)
    prev = np.eye(4)
    good = TrackResult(np.eye(4), 1.0, 0.01, 100)
    assert det.check(good, prev, True) is None
    nan_pose = np.eye(4)
    nan_pose[0, 3] = np.nan
    assert "non-finite" in det.check(TrackResult(nan_pose, 1.0, 0.01, 100), prev, True)
    jump = np.eye(4)
    jump[:3, 3] = [0.3, 0, 0]
    assert "jump" in det.check(TrackResult(jump, 1.0, 0.01, 100), prev, True)
    bad = TrackResult(np.eye(4), 1.0, 0.5, 100)
    assert det.check(bad, prev, True) is None  # 1st bad RGB-D frame
    assert det.check(bad, prev, False) is None  # event-only frames do not count
    assert "residual" in det.check(bad, prev, True)  # 2nd consecutive
    det2 = LostDetector(cfg.tracking)
    assert det2.check(bad, prev, True) is None
    assert det2.check(good, prev, True) is None  # a good frame resets the count
    assert det2.check(bad, prev, True) is None


def test_tracking_loss_masks_outliers_and_holes():
    gd = torch.tensor([1.0, 1.0, 1.0, 0.0, 1.0])
    d = torch.tensor([1.01, 0.99, 1.0, 0.5, 5.0])  # ray 4 is an outlier, ray 3 a hole
    var = torch.full((5,), 1e-4)
    rgb = torch.zeros(5, 3)
    out = tracking_loss(gd, rgb, d, rgb, var, 0.5, handle_dynamic=True)
    assert out.n_used == 3
    assert float(out.loss) == pytest.approx((0.01 + 0.01 + 0.0) / 0.01, rel=1e-4)


def test_rgbd_tracking_of_a_perturbed_pose_decreases_the_error():
    """Real tracker + renderer against the exact toy scene (no learned map). Outlier masking
    is off: at a pose a few cm off, the 10x-median rule drops the rays that disagree most, so the
    masked loss of the initial guess can be the smallest and "best pose" would keep it."""
    torch.manual_seed(0)
    cfg = cfg_for("tracking.pixels=150",
                  "tracking.handle_dynamic=false")
    model = slam_toy.AnalyticScene()
    ds = slam_toy.ToyDataset(3)
    f = ds[1]
    init = f.c2w.copy()
    init[:3, 3] += [0.025, -0.015, 0.015]
    tr = Tracker(cfg.tracking, cfg.rendering, ds.camera, CPU, seed=1)
    res = tr.track(model, f.rgb, f.depth, init, iters=15, lr=0.003)
    before = np.linalg.norm(init[:3, 3] - f.c2w[:3, 3])
    after = np.linalg.norm(res.c2w[:3, 3] - f.c2w[:3, 3])
    assert res.ok and np.isfinite(res.loss)
    assert after < 0.75 * before


def test_tracker_leaves_no_grad_on_model_parameters():
    from evennicer.slam.model import SceneModel
    from evennicer.slam.model.grids import scene_bound

    cfg = cfg_for("tracking.pixels=50")
    ds = slam_toy.ToyDataset(2)
    model = SceneModel(cfg.grid, cfg.decoders, scene_bound(cfg.grid, ds.bound), CPU)
    f = ds[1]
    tr = Tracker(cfg.tracking, cfg.rendering, ds.camera, CPU)
    res = tr.track(model, f.rgb, f.depth, f.c2w, iters=2)
    assert res.iters == 2
    assert all(p.grad is None for p in model.parameters())
    assert all(p.requires_grad for p in model.parameters())  # flags restored


def test_lm_steps_cut_a_rotation_error_adam_leaves_in_as_many_iterations():
    """tracking.lm_iters: LM on the RGB-D residuals (fixed rays, fixed depth normalisation)
    takes a 4 degree / 4 cm offset on the exact toy scene below 1 degree of rotation in 3 steps;
    Adam at NICE-SLAM's lr moves the pose by about lr per iteration, so 8 iterations leave most
    of it. The translation is not asserted: on this 64x48 toy the fixed rays' samples (placed
    around the measured depth) bias it, and LM moves it further than Adam does."""
    from evennicer.geometry import rotation_angle_deg, so3_exp

    model = slam_toy.AnalyticScene()
    ds = slam_toy.ToyDataset(3)
    f = ds[1]
    init = f.c2w.copy()
    init[:3, :3] = init[:3, :3] @ so3_exp(torch.tensor([0.0, np.radians(4.0), 0.0])).double().numpy()
    init[:3, 3] += [0.03, -0.02, 0.02]

    def rot_err(T):
        return rotation_angle_deg(T[:3, :3].T @ f.c2w[:3, :3])

    base = ("tracking.pixels=150", "tracking.handle_dynamic=false")
    cfg = cfg_for(*base, "tracking.lm_iters=3")
    lm = Tracker(cfg.tracking, cfg.rendering, ds.camera, CPU, seed=1).track(
        model, f.rgb, f.depth, init, iters=8)
    adam = Tracker(cfg_for(*base).tracking, cfg.rendering, ds.camera, CPU, seed=1).track(
        model, f.rgb, f.depth, init, iters=8)
    assert rot_err(lm.c2w) < 1.0 and rot_err(adam.c2w) > 2.5, (rot_err(lm.c2w), rot_err(adam.c2w))
    tr = Tracker(cfg.tracking, cfg.rendering, ds.camera, CPU, seed=1)
    no_depth = tr.lm_refine(model, f.rgb, np.zeros_like(f.depth), init, 3)
    np.testing.assert_array_equal(no_depth, init)  # nothing to measure: the guess is kept
