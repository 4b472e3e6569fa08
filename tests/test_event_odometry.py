"""slam.event_odometry on a scene with a known answer: a textured slanted plane about 2 m in
front of the reference camera, the current image made by exact warping, events by the ideal event model
(log-intensity change quantised to C); independent of the map and the renderer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter, map_coordinates
from scipy.spatial.transform import Rotation

from evennicer.geometry import PinholeCamera
from evennicer.slam import event_odometry as eo

ITERS, ROBUST = eo.ITERS, eo.ROBUST
build_levels, event_odometry = eo.build_levels, eo.event_odometry
halve, halve_camera, level_residuals = eo.halve, eo.halve_camera, eo.level_residuals

CAM = PinholeCamera(120, 160, 150.0, 150.0, 79.5, 59.5)
C = 0.1


def _texture(seed: int = 0) -> np.ndarray:
    g = np.random.default_rng(seed)
    t = gaussian_filter(g.normal(size=(CAM.height + 80, CAM.width + 80)), 3.0)
    t = (t - t.min()) / (t.max() - t.min())
    return np.log(0.15 + 0.7 * t)  # log intensity of a plane larger than the view


def _scene(rotvec_deg, trans, seed=0):
    """(ref log image (H, W), ref depth (H, W), events (2, H, W), true relative pose (4, 4))."""
    tex = _texture(seed)
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    m[:3, 3] = trans
    v, u = np.mgrid[0:CAM.height, 0:CAM.width].astype(np.float64)

    n = np.array([0.5, 0.0, 1.0])  # the plane n . X = 2 in the reference frame

    def look(pose):  # log image of the plane seen from pose (cam -> ref), and its z-depth
        d = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u)], -1)
        s = (2.0 - n @ pose[:3, 3]) / ((d @ pose[:3, :3].T) @ n)
        x = pose[:3, 3] + s[..., None] * (d @ pose[:3, :3].T)
        qu = CAM.fx * x[..., 0] / x[..., 2] + CAM.cx + 40
        qv = CAM.fy * x[..., 1] / x[..., 2] + CAM.cy + 40
        return map_coordinates(tex, [qv, qu], order=3, mode="nearest"), s

    ref_log, depth = look(np.eye(4))
    cur_log, _ = look(m)
    n = np.trunc((cur_log - ref_log) / C)
    events = np.stack([np.maximum(-n, 0), np.maximum(n, 0)]).astype(np.float32)
    return ref_log.astype(np.float32), depth.astype(np.float32), events, m


def _rot_err_deg(a, b):
    return np.degrees(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude())


def test_halve_means_blocks_and_skips_holes():
    x = torch.arange(16, dtype=torch.float32).reshape(4, 4)
    out, _ = halve(x)
    assert torch.equal(out, torch.tensor([[2.5, 4.5], [10.5, 12.5]]))
    valid = x != 0
    d, ok = halve(x, valid)
    assert float(d[0, 0]) == pytest.approx((1 + 4 + 5) / 3) and bool(ok.all())
    cam2 = halve_camera(CAM)
    assert (cam2.height, cam2.width, cam2.fx, cam2.cx) == (60, 80, 75.0, 39.5)


def test_residuals_are_small_at_the_true_pose_only():
    """The residuals (in events) at the true pose are below one event on average (the
    quantisation step), and clearly not at the reference pose."""
    ref_log, depth, ev, m = _scene([1.0, -2.0, 0.5], [0.01, 0.0, 0.0])
    lv = build_levels(CAM, ref_log, depth, ev, C, 1, torch.device("cpu"))
    at_true = level_residuals(lv[0], torch.eye(4), torch.tensor(m, dtype=torch.float32), C)
    at_ref = level_residuals(lv[0], torch.eye(4), torch.eye(4), C)
    assert float(at_true.abs().mean()) < 0.5 < float(at_ref.abs().mean())


@pytest.mark.parametrize("rotvec,trans", [([2.0, -3.0, 1.0], [0.0, 0.0, 0.0]),
                                          ([-4.0, 1.5, 0.0], [0.003, -0.002, 0.0])])
def test_odometry_recovers_the_rotation_from_events(rotvec, trans):
    """From the reference pose (3-5 degrees off), events alone give the rotation to < 0.3 deg."""
    ref_log, depth, ev, m = _scene(rotvec, trans)
    lv = build_levels(CAM, ref_log, depth, ev, C, len(ITERS), torch.device("cpu"))
    est = event_odometry(lv, np.eye(4), np.eye(4), C, ITERS, ROBUST, rotation_only=True)
    assert _rot_err_deg(np.eye(4), m) > 3.0
    assert _rot_err_deg(est, m) < 0.3
    np.testing.assert_array_equal(est[:3, 3], 0.0)  # rotation only: the guess's translation


def test_full_pose_odometry_recovers_rotation_and_translation():
    """6 DoF, 3.4 degrees and 3 cm from the reference: with enough steps both are recovered,
    and the rotation-only variant, which cannot explain the translation, ends further off.
    (Rotation about y and translation along x look alike in a 56-degree view, so the full pose
    converges slowly: ITERS is too few for it here.)"""
    ref_log, depth, ev, m = _scene([1.5, -3.0, 0.5], [0.02, -0.01, 0.02])
    lv = build_levels(CAM, ref_log, depth, ev, C, 4, torch.device("cpu"))
    est = event_odometry(lv, np.eye(4), np.eye(4), C, (10, 10, 10, 10), ROBUST)
    rot = event_odometry(lv, np.eye(4), np.eye(4), C, (10, 10, 10, 10), ROBUST,
                         rotation_only=True)
    assert _rot_err_deg(est, m) < 0.5 < _rot_err_deg(rot, m)
    assert np.linalg.norm(est[:3, 3] - m[:3, 3]) < 0.3 * np.linalg.norm(m[:3, 3])



def test_odometry_ignores_what_a_narrower_event_camera_does_not_see():
    """An event camera that sees the left 55 % of the frame only (its events are zero on the rest,
    as an offset, narrower event camera's warped images are): read as "no events", the unseen part
    pulls the rotation towards the reference pose (3.5 deg off here); with the coverage mask the
    events it sees still give the rotation to < 0.3 deg (0.13)."""
    ref_log, depth, ev, m = _scene([2.0, -3.0, 1.0], [0.0, 0.0, 0.0])
    cover = np.zeros((CAM.height, CAM.width), bool)
    cover[:, : int(0.55 * CAM.width)] = True
    ev = ev * cover
    est = {}
    for name, cov in (("masked", cover), ("unmasked", None)):
        lv = build_levels(CAM, ref_log, depth, ev, C, len(ITERS), torch.device("cpu"), coverage=cov)
        est[name] = event_odometry(lv, np.eye(4), np.eye(4), C, ITERS, ROBUST, rotation_only=True)
    assert _rot_err_deg(est["masked"], m) < 0.3 and _rot_err_deg(est["unmasked"], m) > 1.0
