"""Sensor realism in ``evennicer synth``: the Kinect v1 depth model (``--sensor kinect``) and motion
blur (``--blur``), against the model's formulas and sub-frame renders."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from evennicer.cli.main import main as cli_main
from evennicer.data.synth import (
    BLUR_SUBFRAMES,
    DEPTH_SCALE,
    build_scene,
    default_camera,
    frame_rng,
    generate,
    incidence_cos,
    kinect_depth,
    load_scene,
    render_blurred,
    subframe_times,
)
from evennicer.data.synth.sensor import (
    DISPARITY_STEP,
    KINECT_BASELINE,
    MAX_INCIDENCE_DEG,
    SENSOR_BF,
    Z_MAX,
    Z_MIN,
    axial_sigma,
    baseline_focal,
    pixel_rays,
)
from evennicer.geometry import PinholeCamera

W, H, N = 64, 48, 6
CAM640 = PinholeCamera(480, 640, 580.0, 580.0, 319.5, 239.5)  # the Kinect v1's own IR camera
MID = BLUR_SUBFRAMES // 2


def flat(z: float, shape=(H, W)) -> np.ndarray:
    return np.full(shape, z, dtype=np.float64)


# ---------------------------------------------------------------- Kinect v1 depth model


def test_constants_and_sigma_are_the_papers():
    assert baseline_focal(CAM640) == pytest.approx(0.075 * 580.0)
    assert baseline_focal(default_camera(W, H)) == pytest.approx(KINECT_BASELINE * default_camera(W, H).fx)
    assert SENSOR_BF == pytest.approx(0.075 * 580.0)
    assert axial_sigma(1.0, 0.0) == pytest.approx(0.0012 + 0.0019 * 0.6**2)
    th = np.radians(60.0)
    want = 0.0012 + 0.0019 * 1.6**2 + 0.0001 / np.sqrt(2.0) * th**2 / (np.pi / 2 - th) ** 2
    assert axial_sigma(2.0, th) == pytest.approx(want)


@pytest.mark.parametrize("theta_deg", [0.0, 70.0])
def test_noise_std_matches_the_model(theta_deg):
    """Flat wall at several distances: std(noisy - clean) = sigma_z(z, theta) with the rounding's
    q^2 / 12 added (q = the disparity step's depth spacing at z); no bias, no holes."""
    rng = np.random.default_rng(0)
    bf = SENSOR_BF
    th = np.radians(theta_deg)
    for z in (0.8, 1.5, 2.5, 3.5, 4.2):
        out = kinect_depth(flat(z, (480, 640)), flat(np.cos(th), (480, 640)), CAM640, rng)
        assert (out > 0).all()
        d = bf / z
        q = bf / (d - DISPARITY_STEP / 2) - bf / (d + DISPARITY_STEP / 2)
        want = np.hypot(axial_sigma(z, th), q / np.sqrt(12))
        err = out.astype(np.float64) - z
        assert err.std() == pytest.approx(want, rel=0.03), z
        assert abs(err.mean()) < 0.1 * want, z


def test_depth_lies_on_the_disparity_steps():
    """The real sensor's steps at any rendered size: disparity SENSOR_BF / z in 1/8 px."""
    cam = default_camera(W, H)
    bf = SENSOR_BF
    clean = np.linspace(0.6, 4.4, 480 * 640).reshape(480, 640)  # finer than the 1 mm steps at 0.6 m
    out = kinect_depth(clean, np.ones_like(clean), cam, frame_rng(0, 0), lateral_px=0).astype(np.float64)
    assert (out > 0).all()
    k = bf / out / DISPARITY_STEP  # disparity in 1/8 px
    assert np.abs(k - np.round(k)).max() < 1e-4
    ks = np.unique(np.round(k).astype(int))
    assert (np.diff(ks) == 1).all()  # the ramp covers every step between its ends
    levels = np.unique(out)  # ascending depth = descending disparity: spacing bf/d - bf/(d + step)
    want = bf / (ks[::-1][1:] * DISPARITY_STEP) - bf / (ks[::-1][:-1] * DISPARITY_STEP)
    np.testing.assert_allclose(np.diff(levels), want, rtol=1e-4)  # float32 levels


def test_noise_is_reproducible_per_frame():
    cam = default_camera(W, H)
    z, c = flat(2.0), flat(0.9)
    a = kinect_depth(z, c, cam, frame_rng(3, 5))
    assert np.array_equal(a, kinect_depth(z, c, cam, frame_rng(3, 5)))
    assert not np.array_equal(a, kinect_depth(z, c, cam, frame_rng(3, 6)))
    assert not np.array_equal(a, kinect_depth(z, c, cam, frame_rng(4, 5)))


def test_holes_out_of_range_and_at_grazing_angles():
    cam = default_camera(W, H)
    one = flat(1.0)
    for z, valid in [(0.0, False), (0.3, False), (0.99 * Z_MIN, False), (1.01 * Z_MIN, True), (2.0, True),
                     (0.99 * Z_MAX, True), (1.01 * Z_MAX, False), (6.0, False)]:
        out = kinect_depth(flat(z), one, cam, frame_rng(0, 1))
        assert (out > 0).all() if valid else (out == 0).all(), z
    for deg, valid in [(MAX_INCIDENCE_DEG - 1, True), (MAX_INCIDENCE_DEG + 1, False), (89.9, False)]:
        out = kinect_depth(flat(2.0), flat(np.cos(np.radians(deg))), cam, frame_rng(0, 2))
        assert (out > 0).all() if valid else (out == 0).all(), deg


def test_shadow_band_beside_a_step_on_the_far_side_only():
    """Projector at +x: a foreground on the right leaves ~ b f (1/z_near - 1/z_far) pixels of the
    background left of its edge unlit; a foreground on the left leaves no hole; a small step none."""
    cam = default_camera(W, H)
    bf = baseline_focal(cam)
    one = flat(1.0)
    z_far, z_near, e = 3.0, 1.0, W // 2
    step = flat(z_far)
    step[:, e:] = z_near  # near on the right (the projector's side)
    out = kinect_depth(step, one, cam, frame_rng(0, 3), lateral_px=0)
    width = int(np.ceil(bf * (1 / z_near - 1 / z_far) - 0.5))
    assert width >= 2
    holes = out == 0
    assert (holes.all(0) == holes.any(0)).all()  # whole columns
    assert list(np.nonzero(holes.all(0))[0]) == list(range(e - width, e))
    # the same holes with the lateral noise on (the shadow is geometry); the noise moves the edge
    jit = kinect_depth(step, one, cam, frame_rng(0, 3))
    assert np.array_equal(jit == 0, holes)
    assert 0 < (jit[:, e] > 2).mean() < 1  # the near edge column reads the background sometimes
    assert (jit[:, e + 1 :] < 1.5).all() and (jit[:, : e - width - 1] > 2).all()  # off the edge: as is
    # foreground on the left: nothing hidden from the projector
    assert (kinect_depth(step[:, ::-1], one, cam, frame_rng(0, 3), lateral_px=0) > 0).all()
    # a step of less than a pixel of disparity: no hole
    small = flat(2.0)
    small[:, e:] = 1.96
    assert (kinect_depth(small, one, cam, frame_rng(0, 3), lateral_px=0) > 0).all()


def _look(yaw: float, centre=(0.0, 0.0, 1.25)) -> np.ndarray:
    """OpenCV camera-to-world at ``centre`` looking along world (cos yaw, sin yaw, 0), z up."""
    f = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([np.cross(down, f), down, f], 1)
    T[:3, 3] = centre
    return T


def test_incidence_cos_on_the_bare_rooms_wall():
    scene = build_scene("bare", 0, frames=2, width=W, height=H)  # 4 x 3 m: the +x wall at x = 2
    cam = PinholeCamera(25, 33, 64.0, 64.0, 16.0, 12.0)  # narrow: every ray hits the +x wall
    c2w = _look(0.0)
    cos = incidence_cos(scene, c2w, cam)
    d = pixel_rays(cam).astype(np.float64)
    np.testing.assert_allclose(cos.ravel(), 1 / np.linalg.norm(d, axis=1), atol=1e-5)
    _, depth = scene.render(c2w, cam, supersample=1)
    np.testing.assert_allclose(depth, 2.0, atol=1e-5)
    cos30 = incidence_cos(scene, _look(np.radians(30)), cam)
    assert cos30[12, 16] == pytest.approx(np.cos(np.radians(30)), abs=1e-5)  # the centre pixel


# ---------------------------------------------------------------- motion blur


@pytest.fixture(scope="module")
def moving():
    return build_scene("room0", 1, frames=N, width=W, height=H, fast=True)


def test_subframe_times_cover_the_exposure():
    ts = subframe_times(1.0, 0.018)
    assert len(ts) == BLUR_SUBFRAMES and BLUR_SUBFRAMES % 2 == 1
    assert ts[MID] == 1.0
    np.testing.assert_allclose(np.diff(ts), 0.018 / BLUR_SUBFRAMES)
    assert ts[0] - 0.018 / BLUR_SUBFRAMES / 2 == pytest.approx(1.0 - 0.009)
    assert ts[-1] + 0.018 / BLUR_SUBFRAMES / 2 == pytest.approx(1.0 + 0.009)


def test_blur_is_the_mean_of_the_subframe_renders(moving):
    cam = moving.camera
    t = moving.timestamps[3]
    poses = moving.pose_at(subframe_times(t, 0.02))
    rgb, depth = render_blurred(moving, poses, cam, supersample=1)
    renders = [moving.render(p, cam, supersample=1) for p in poses]
    mean = np.mean(np.stack([r for r, _ in renders]).astype(np.float64), axis=0)
    assert rgb.dtype == np.float32 and rgb.shape == (H, W, 3)
    np.testing.assert_allclose(rgb, mean, rtol=0, atol=1e-7)
    assert np.array_equal(depth, renders[MID][1])  # the depth is the frame time's
    sharp, sharp_depth = moving.render(moving.pose_at(t), cam, supersample=1)
    assert np.array_equal(depth, sharp_depth)
    assert np.abs(rgb - sharp).mean() > 2e-3  # a moving camera blurs
    still = render_blurred(moving, np.repeat(moving.pose_at(t)[None], BLUR_SUBFRAMES, 0), cam, 1)
    assert np.array_equal(still[0], sharp) and np.array_equal(still[1], sharp_depth)


# ---------------------------------------------------------------- evennicer synth, end to end

ARGS = ["--frames", str(N), "--width", str(W), "--height", str(H), "--seed", "2", "--supersample", "1"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("sensor")
    assert cli_main(["synth", "office4", "--out", str(root / "ideal"), *ARGS, "--quiet"]) == 0
    assert cli_main(["synth", "office4", "--out", str(root / "real"), *ARGS, "--quiet", "--sensor",
                     "kinect", "--blur", "--exposure-ms", "25"]) == 0
    generate("office4", root / "before", frames=N, width=W, height=H, seed=2, supersample=1, progress=False)
    return root


def _files(d: Path) -> dict:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_ideal_sensor_without_blur_is_byte_identical(runs):
    a, b = _files(runs / "ideal"), _files(runs / "before")
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)
    meta = json.loads(a["meta.json"])
    assert meta["sensor"] == "ideal" and meta["blur_exposure_s"] == 0.0


def test_kinect_and_blur_end_to_end(runs):
    real, ideal = runs / "real", runs / "ideal"
    meta = json.loads((real / "meta.json").read_text())
    assert meta["sensor"] == "kinect" and meta["blur_exposure_s"] == pytest.approx(0.025)
    for name in ("traj.txt", "mesh.ply", "camera.yaml"):  # ground truth unchanged
        assert (real / name).read_bytes() == (ideal / name).read_bytes(), name
    scene = load_scene(real)
    poses = scene.pose_at(scene.timestamps)
    cam = scene.camera
    lost = 0
    for i in range(N):
        dr = cv2.imread(str(real / f"results/depth{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        di = cv2.imread(str(ideal / f"results/depth{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert not np.array_equal(dr, di)
        lost += int(((dr == 0) & (di > 0)).sum())
        if i in (0, N - 1):  # the written depth is the model on the frame's render, seeded per frame
            _, clean = scene.render(poses[i], cam, supersample=1)
            want = kinect_depth(clean, incidence_cos(scene, poses[i], cam), cam, frame_rng(2, i))
            assert np.array_equal(dr, np.round(want.astype(np.float64) * DEPTH_SCALE).astype(np.uint16))
            # the written frame is the JPEG of the sub-frame mean
            sub = scene.pose_at(subframe_times(scene.timestamps[i], 0.025))
            sub[MID] = poses[i]
            rgb, _ = render_blurred(scene, sub, cam, supersample=1)
            bgr = cv2.cvtColor(np.round(rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
            jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1]
            written = cv2.imread(str(real / f"results/frame{i:06d}.jpg"))
            assert np.array_equal(cv2.imdecode(jpg, cv2.IMREAD_COLOR), written)
            sharp = cv2.imread(str(ideal / f"results/frame{i:06d}.jpg"))
            assert np.abs(written.astype(int) - sharp).mean() > 0.5
    assert lost > 0  # holes where the ideal depth had values


def _code(argv) -> int:
    try:
        return cli_main(argv)
    except SystemExit as e:  # argparse's own errors (one line, exit 2)
        return e.code


@pytest.mark.parametrize(
    "extra",
    [
        ["--exposure-ms", "10"],  # without --blur
        ["--blur", "--exposure-ms", "0"],
        ["--blur", "--exposure-ms", "-5"],
        ["--blur", "--exposure-ms", "33.4"],  # the frame interval is 33.3 ms
        ["--blur", "--exposure-ms", "nan"],
        ["--sensor", "tof"],
    ],
)
def test_bad_options_are_one_line_errors(extra, tmp_path, capsys):
    out = tmp_path / "x"
    assert _code(["synth", "room0", "--out", str(out), "--frames", "2", "--width", "16", "--height", "12",
                  *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and extra[-2] in err, err
    assert not out.exists()
