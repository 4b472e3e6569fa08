"""The RPG DAVIS346 readers (``rpg``, ``rpg_event``, ``rpg_event_dense``) and presets, on
synthetic scenes written in the RPG layout by ``events.rpg_export.export_rpg``."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import slam_toy as toy
from evennicer.config import load_config
from evennicer.config.loader import build
from evennicer.config.schema import CameraConfig, DataConfig
from evennicer.data import SparseRGBD, open_dataset
from evennicer.data.rpg import (
    RPG_CAMERA,
    RPGDenseDataset,
    RPGEventDataset,
    read_rpg_event_png,
    write_rpg_event_png,
)
from evennicer.data.validate import validate_dataset
from evennicer.errors import ConfigError, DataError
from evennicer.events.attach import attach_events, check_event_source
from evennicer.events.intensity import esim_py_log_image
from evennicer.events.pairs import pair_counts
from evennicer.events.rpg_export import (
    distorted_ray_directions,
    export_rpg,
    render_distorted,
    to_gray8,
)
from evennicer.geometry import PinholeCamera

N = 8
# a stronger 8-parameter (rational) model than the DAVIS's, so that undistortion moves the
# corners by several pixels at 64x48
DIST = (-0.12, 0.03, 0.002, -0.0015, -0.002, 0.01, -0.002, 0.001)


class ToyScene:
    """slam_toy's room (smooth textures, a box inside) behind the scene interface the exporter
    uses: ``cast``, ``surface_colour``, ``render``, ``pose_at``, ``timestamps``, ``camera``."""

    camera = toy.CAMERA

    def __init__(self, n: int):
        self.timestamps = np.arange(n) / 30.0

    def pose_at(self, t):
        """slam_toy.trajectory, continuous in time (frame i at i / 30 s)."""
        x = np.asarray(t, float) * 30.0

        def one(i: float) -> np.ndarray:
            P = np.eye(4)
            P[:3, :3] = Rotation.from_euler("yx", [0.4 * i, 0.2 * i], degrees=True).as_matrix()
            P[:3, 3] = [0.01 * i, -0.1 + 0.003 * i, -0.7 + 0.005 * i]
            return P

        return one(float(x)) if x.ndim == 0 else np.stack([one(i) for i in x])

    def cast(self, c2w, dirs):
        dw = np.asarray(dirs, float) @ c2w[:3, :3].T
        o = c2w[:3, 3]
        t_room = toy._ray_aabb(o, dw, toy.ROOM, inside=True)
        t_box = toy._ray_aabb(o, dw, toy.BOX, inside=False)
        return (np.minimum(t_room, t_box).astype(np.float32), (t_box < t_room).astype(np.int64),
                dw.astype(np.float32))

    def surface_colour(self, p, ids):
        rgb = toy.texture(p)
        return np.where(ids[:, None] == 1, 0.8 * rgb[:, [2, 0, 1]], rgb).astype(np.float32)

    def render(self, c2w, camera, supersample=2):
        rgb = render_distorted(self, c2w, camera, supersample)
        t, _, _ = self.cast(c2w, distorted_ray_directions(camera, 1)[0])
        return rgb, np.where(np.isfinite(t), t, 0.0).reshape(camera.height, camera.width)


def test_toy_scene_is_slam_toys():
    sc = ToyScene(N)
    np.testing.assert_array_equal(sc.pose_at(sc.timestamps), toy.trajectory(N))
    rgb, depth = sc.render(sc.pose_at(0.1), toy.CAMERA, 1)
    ref_rgb, ref_depth = toy.render(sc.pose_at(0.1))
    assert np.abs(rgb - ref_rgb).max() < 1e-6 and np.abs(depth - ref_depth).max() < 1e-6


@pytest.mark.parametrize("dist", [DIST, tuple(RPG_CAMERA["distortion"])], ids=["strong", "davis"])
def test_round_trip_on_smooth_surfaces_is_within_quantisation(dist, tmp_path):
    """On a smoothly textured scene undistortion recovers the pinhole image to the uint8 steps
    (away from depth edges, where one bilinear interpolation is not enough), poses exactly."""
    sc = ToyScene(N)
    exp = export_rpg(sc, tmp_path, distortion=dist)
    ds = _open(exp)
    plain = _open(exp, cam=_camera_cfg(exp, distortion=[]))
    np.testing.assert_allclose(ds.poses, toy.trajectory(N), atol=2e-9)
    pin = exp.camera.undistorted()
    inside = _interior(exp)
    worst, worst_plain = [], []
    for i in range(N):
        ref_rgb, ref_depth = sc.render(ds.poses[i], pin, 2)
        ref = to_gray8(ref_rgb).astype(np.float32) / 255.0
        gy, gx = np.gradient(ref_depth)
        flat = (np.hypot(gx, gy) < 0.05).astype(np.uint8)
        smooth = inside & (cv2.erode(flat, np.ones((5, 5), np.uint8)) > 0)
        assert smooth.mean() > 0.3
        err = np.abs(ds[i].rgb[..., 0] - ref)
        assert err[inside].mean() < 0.003
        worst.append(err[smooth].max())
        worst_plain.append(np.abs(plain[i].rgb[..., 0] - ref)[smooth].max())
        assert np.abs(ds[i].depth - ref_depth).max() <= 0.5e-3 + 1e-6
    assert max(worst) <= 2.5 / 255, worst
    assert min(worst_plain) > 3 * max(worst), (worst, worst_plain)


@pytest.fixture(scope="module")
def scene():
    from evennicer.data.synth import build_scene

    return build_scene("room0", 0, frames=N, width=64, height=48, speed=1.5)


@pytest.fixture(scope="module")
def exported(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("Datasets")
    return export_rpg(scene, out, recording="recording3", distortion=DIST, densities=(1, 4))


def _camera_cfg(exp, **kw) -> CameraConfig:
    cam = exp.camera
    vals = dict(height=cam.height, width=cam.width, fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
                distortion=list(cam.distortion), png_depth_scale=1000.0)
    vals.update(kw)
    return build(CameraConfig, vals, {"": "test"}, "camera.")


def _open(exp, kind="rpg_event", cam=None, **data):
    d = DataConfig(dataset=kind, path=str(exp.path), **data)
    return open_dataset(cam or _camera_cfg(exp), d)


def _interior(exp, margin: int = 2) -> np.ndarray:
    """Pixels of the undistorted image whose source lies inside the distorted one (the rest is
    the remap's black border), less a margin."""
    cam = exp.camera
    mx, my = cv2.initUndistortRectifyMap(cam.K, np.asarray(cam.distortion), None, cam.K,
                                         (cam.width, cam.height), cv2.CV_32FC1)
    return ((mx >= margin) & (mx <= cam.width - 1 - margin) & (my >= margin)
            & (my <= cam.height - 1 - margin))


def test_distorted_rays_reproject_to_their_pixels():
    cam = PinholeCamera(48, 64, 40.0, 41.0, 31.5, 23.5, DIST)
    d = distorted_ray_directions(cam, 1)[0]
    uv, _ = cv2.projectPoints(d, np.zeros(3), np.zeros(3), cam.K, np.asarray(DIST))
    v, u = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(uv.reshape(-1, 2), np.stack([u.ravel(), v.ravel()], 1), atol=1e-6)
    # a model that folds over inside the image has no such rays: one line naming it
    with pytest.raises(DataError, match=r"the model folds over inside the image"):
        distorted_ray_directions(PinholeCamera(48, 64, 40.0, 41.0, 31.5, 23.5,
                                               (-0.22, 0.06, 0.0, 0.0, -0.01, 0.04, -0.01, 0.005)))


def test_undistorted_render_matches_the_scene_renderer(scene):
    """Without distortion the exporter's ray-cast is the scene's own render (same sub-pixel
    rays), so the distorted path differs from it only by the directions."""
    cam = scene.camera
    c2w = scene.pose_at(scene.timestamps[3])
    mine = render_distorted(scene, c2w, cam, 2)
    ref, _ = scene.render(c2w, cam, supersample=2)
    assert np.abs(mine - ref).max() < 1e-4


def test_round_trip_recovers_poses_images_and_depth(scene, exported):
    ds = _open(exported)
    assert isinstance(ds, RPGEventDataset) and len(ds) == N
    np.testing.assert_allclose(ds.poses, scene.pose_at(scene.timestamps[:N]), atol=2e-9)
    pin = exported.camera.undistorted()
    assert ds.camera == pin
    inside = _interior(exported)
    # the same files read without undistortion: what the test would see if it were not applied
    plain = _open(exported, cam=_camera_cfg(exported, distortion=[]))
    errs, plain_errs = [], []
    for i in range(N):
        f = ds[i]
        ref_rgb, ref_depth = scene.render(ds.poses[i], pin, supersample=2)
        ref = to_gray8(ref_rgb).astype(np.float32) / 255.0
        assert f.rgb.shape == (48, 64, 3)
        np.testing.assert_array_equal(f.rgb[..., 0], f.rgb[..., 2])  # gray replicated
        errs.append(np.abs(f.rgb[..., 0] - ref)[inside].mean())
        plain_errs.append(np.abs(plain[i].rgb[..., 0] - ref)[inside].mean())
        # depth: on the pinhole grid as written (not undistorted), 1 mm steps
        assert np.abs(f.depth - ref_depth).max() <= 0.5e-3 + 1e-6
    # room0's textures vary within a pixel at 64x48: one bilinear interpolation costs ~3/255
    assert max(errs) < 0.016, errs
    assert min(plain_errs) > 1.8 * max(errs), (errs, plain_errs)


def test_frames_are_grayscale_pngs_and_the_pose_file_is_replicas(exported):
    res = exported.path / "results"
    img = cv2.imread(str(res / "frame000000.png"), cv2.IMREAD_UNCHANGED)
    assert img.ndim == 2 and img.dtype == np.uint8 and img.shape == (48, 64)
    d = cv2.imread(str(res / "depth000000.png"), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16
    lines = (exported.path / "traj.txt").read_text().split("\n")
    assert len([ln for ln in lines if ln.strip()]) == N
    assert all(len(ln.split()) == 16 for ln in lines if ln.strip())
    assert sorted(p.name for p in exported.path.parent.parent.iterdir()) == ["RPG", "RPG_event"]
    assert sorted(p.name for p in (exported.path.parent.parent / "RPG_event").iterdir()) == \
        ["recording3", "recording3_density4"]


def test_event_png_channels_are_rgb_pos_neg_zero(tmp_path):
    rng = np.random.default_rng(0)
    counts = rng.integers(0, 70, (2, 5, 7)).astype(np.int32)
    p = tmp_path / "e.png"
    write_rpg_event_png(p, counts)
    rgb = cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(rgb[..., 0], counts[1])  # R = positive
    np.testing.assert_array_equal(rgb[..., 1], counts[0])  # G = negative
    assert not rgb[..., 2].any()
    np.testing.assert_array_equal(read_rpg_event_png(p), counts)  # [neg, pos]


def test_events_of_frame_i_are_the_pair_before_it_undistorted_like_colour(exported):
    ds = attach_events(_open(exported))  # the default folder: ../../RPG_event/recording3
    files = sorted((exported.events[1]).glob("*.png"))
    assert len(files) == N - 1
    assert not ds.events(0).any()
    raw = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
           for p in sorted((exported.path / "results").glob("frame*"))]
    for i in range(1, N):
        want = pair_counts(esim_py_log_image(raw[i - 1]), esim_py_log_image(raw[i]), is_log=True)
        np.testing.assert_array_equal(read_rpg_event_png(files[i - 1]), np.minimum(want, 255))
        np.testing.assert_array_equal(ds.events(i), ds.prepare_events(np.minimum(want, 255)))
    # without distortion the counts arrive unchanged (int32)
    plain = attach_events(_open(exported, cam=_camera_cfg(exported, distortion=[])))
    got = plain.events(3)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, read_rpg_event_png(files[2]))
    # undistortion moves the events where the undistorted frames' own events are
    ref_ev = pair_counts(esim_py_log_image(np.round(ds[2].rgb[..., 0] * 255).astype(np.uint8)),
                         esim_py_log_image(np.round(ds[3].rgb[..., 0] * 255).astype(np.uint8)),
                         is_log=True)
    inside = _interior(exported, 3)

    def corr(a, b):
        a, b = a.sum(0)[inside].astype(float), b.sum(0)[inside].astype(float)
        return float(np.corrcoef(a, b)[0, 1])

    assert corr(ds.events(3), ref_ev) > corr(got, ref_ev) + 0.05


def test_dense_variant_poses_rgbd_and_events(scene, exported):
    ds = attach_events(_open(exported, "rpg_event_dense", density=4))
    assert isinstance(ds, RPGDenseDataset)
    n = 4 * (N - 1) + 1
    assert len(ds) == n
    td = np.interp(np.arange(n) / 4, np.arange(N), scene.timestamps[:N])
    np.testing.assert_allclose(ds.poses, scene.pose_at(td), atol=2e-9)
    np.testing.assert_allclose(ds.timestamps[::4], _open(exported).timestamps)
    plain = _open(exported)
    for j in (0, 1, 3, 4, 9, n - 1):
        f = ds[j]
        if j % 4 == 0:
            np.testing.assert_array_equal(f.rgb, plain[j // 4].rgb)
            np.testing.assert_array_equal(f.depth, plain[j // 4].depth)
        else:
            assert f.rgb is None and f.depth is None
            with pytest.raises(DataError, match="has no RGB-D"):
                ds.rgbd(j)
            # the original's placeholders: frame j // 4's images (for the faithful leak only)
            np.testing.assert_array_equal(ds.ground_truth(j).depth, plain[j // 4].depth)
    files = sorted(exported.events[4].glob("*.png"))
    assert len(files) == n - 1
    np.testing.assert_array_equal(ds.events(5), ds.prepare_events(read_rpg_event_png(files[4])))
    assert SparseRGBD(ds, 8).is_rgbd(8)
    with pytest.raises(ConfigError, match=r"events.rgbd_every=5 is not a multiple of data.density=4"):
        SparseRGBD(ds, 5)
    assert validate_dataset(ds)[-1].startswith(f"dataset checked: {N} frames")


def _copy(exp, tmp_path) -> Path:
    root = tmp_path / "Datasets"
    shutil.copytree(exp.path.parent.parent, root)
    return root / "RPG" / exp.path.name


def _one_line(excinfo, needle: str) -> None:
    msg = str(excinfo.value)
    assert "\n" not in msg and needle in msg, msg


def test_missing_files_give_one_line_errors_naming_them(exported, tmp_path):
    cam = _camera_cfg(exported)
    with pytest.raises(DataError) as e:
        open_dataset(cam, DataConfig(dataset="rpg", path=str(tmp_path / "nope")))
    _one_line(e, str(tmp_path / "nope"))
    rec = _copy(exported, tmp_path)

    def opened(kind="rpg_event", **kw):
        return open_dataset(cam, DataConfig(dataset=kind, path=str(rec), **kw))

    (rec / "traj_density4.txt").unlink()
    with pytest.raises(DataError) as e:
        opened("rpg_event_dense", density=4)
    _one_line(e, "traj_density4.txt: pose file is missing")
    with pytest.raises(DataError) as e:  # density 2 has neither poses nor events
        opened("rpg_event_dense", density=2)
    _one_line(e, "traj_density2.txt")
    shutil.rmtree(rec.parent.parent / "RPG_event" / "recording3")
    with pytest.raises(DataError) as e:
        attach_events(opened())
    _one_line(e, str((rec.parent.parent / "RPG_event" / "recording3").resolve()))
    short = tmp_path / "short"
    short.mkdir()
    for p in sorted(exported.events[1].glob("*.png"))[:-1]:
        shutil.copy(p, short / p.name)
    with pytest.raises(DataError) as e:
        attach_events(opened(), short)
    _one_line(e, f"{short}: {N - 2} event PNGs, expected {N - 1}")
    (rec / "results" / "depth000005.png").unlink()
    with pytest.raises(DataError) as e:
        opened()
    _one_line(e, f"{N} frame* files but {N - 1} depth* files")
    (rec / "traj.txt").unlink()
    shutil.copy(exported.path / "results" / "depth000005.png", rec / "results")
    with pytest.raises(DataError) as e:
        opened()
    _one_line(e, "traj.txt: pose file is missing")
    shutil.rmtree(rec / "results")
    with pytest.raises(DataError) as e:
        opened()
    _one_line(e, f"{rec / 'results'}: folder is missing")
    with pytest.raises(DataError) as e:
        open_dataset(cam, DataConfig(dataset="rpg_event_dense", path=str(exported.path), density=4,
                                     stride=2))
    _one_line(e, "data.stride=1")


PRESETS = {"rpg": (False, 1, 1), "rpg_event": (True, 5, 1), "rpg_event_dense": (True, 20, 4)}


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_builds_with_only_the_data_path(name):
    cfg = load_config(f"rpg/{name}", ["data.path=Datasets/RPG/recording3"])
    enabled, tau, density = PRESETS[name]
    assert cfg.data.dataset == name and cfg.data.path == "Datasets/RPG/recording3"
    assert (cfg.events.enabled, cfg.events.rgbd_every, cfg.data.density) == (enabled, tau, density)
    c = cfg.camera
    assert {k: getattr(c, k) for k in RPG_CAMERA} == RPG_CAMERA
    assert c.png_depth_scale == 1000.0
    assert cfg.grid.bound == [[-7.0, 9.4], [-6.5, 3.6], [-9.2, 9.5]]
    assert (cfg.tracking.ignore_edge_w, cfg.tracking.ignore_edge_h) == (30, 30)
    if enabled:
        assert cfg.mapping.every_frame == tau  # one tau (reference 14, item 9)
        assert (cfg.events.weight, cfg.events.scale, cfg.events.kernel_sizes) == (0.025, 0.15, [9])


@pytest.fixture(scope="module")
def davis_export(tmp_path_factory):
    """Three frames at the presets' own DAVIS346 camera and distortion."""
    from evennicer.data.synth import build_scene

    cam = PinholeCamera(260, 346, RPG_CAMERA["fx"], RPG_CAMERA["fy"], RPG_CAMERA["cx"],
                        RPG_CAMERA["cy"])
    sc = build_scene("room0", 0, frames=3, width=64, height=48, speed=1.5)
    out = tmp_path_factory.mktemp("Datasets")
    return export_rpg(sc, out, camera=cam, densities=(1, 4), supersample=1)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_opens_an_rpg_recording_with_only_the_data_path(name, davis_export):
    cfg = load_config(f"rpg/{name}", [f"data.path={davis_export.path}"])
    ds = open_dataset(cfg.camera, cfg.data)
    assert ds.camera.width == 346 and ds.raw_camera.distortion == tuple(RPG_CAMERA["distortion"])
    validate_dataset(ds)
    if cfg.events.enabled:
        attach_events(ds, cfg.data.events_path)
        check_event_source(ds)
        assert ds.events(1).shape == (2, 260, 346) and ds.events(1).sum() > 0
    sparse = SparseRGBD(ds, cfg.events.rgbd_every)
    assert len(sparse) == (3 if name != "rpg_event_dense" else 9)
    assert sparse[0].rgb.shape == (260, 346, 3)


def test_a_tiny_evennicer_run_on_a_dense_recording_completes(tmp_path):
    """`evennicer run rpg/rpg_event_dense` end to end (reduced sizes): the dense frames, events
    and the faithful preset's placeholder depth on event-only frames go through the SLAM loop."""
    import json

    from evennicer.cli.main import main

    exp = export_rpg(ToyScene(3), tmp_path / "Datasets", recording="recording3", densities=(4,),
                     supersample=1)
    tiny = ["rendering.n_samples=8", "rendering.n_surface=4", "tracking.iters=3",
            "tracking.pixels=200", "tracking.ignore_edge_w=4", "tracking.ignore_edge_h=4",
            "mapping.iters=3", "mapping.iters_first=40", "mapping.pixels=96",
            "mapping.color_refine=false", "output.mesh=false", "grid.bound=null",
            "decoders.geometry=pretrained", "decoders.weights=null", "events.scale=0.5",
            "events.rgbd_every=8", "mapping.every_frame=8", "device=cpu"]
    args = ["run", "rpg/rpg_event_dense", "--out", str(tmp_path / "run"), "--quiet", "--set",
            f"data.path={exp.path}"]
    for o in exp.overrides + tiny:
        args += ["--set", o]
    assert main(args) == 0
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert (s["status"], s["frames_processed"], s["tau"]) == ("completed", 9, 8)
    log = (tmp_path / "run" / "log.txt").read_text()
    assert "recording3_density4" in log  # the events checked came from the dense folder
