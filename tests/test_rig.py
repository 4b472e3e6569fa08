"""The rig model (issue 24, items 1 and 2): an event camera with its own sensor, lens, extrinsic and
clock beside the RGB-D camera (``event_camera`` config section, ``events.rig``), read back onto the
frames' grid, and simulated from a synthetic scene."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import slam_toy
from evennicer.config import EventCameraConfig, load_config
from evennicer.data.frame import Dataset
from evennicer.errors import ConfigError, DataError
from evennicer.events import Events, integrate, read_events, write_events_h5
from evennicer.events.attach import attach_events, check_event_source
from evennicer.events.rig import (
    GridWarp,
    drop_hot_pixels,
    grid_to_event_pixels,
    hot_pixel_mask,
    rig_from_config,
)
from evennicer.geometry import PinholeCamera, distort_normalized, project_distorted

EYE = [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]


class DepthDataset(Dataset):
    """Frames of constant depth ``z`` with the real preparation steps (undistortion, crop, resize)."""

    def __init__(self, root: Path, n=6, h=12, w=16, distortion=(), crop_edge=0, out_hw=None, z=2.0):
        raw = PinholeCamera(h, w, 10.0, 10.0, w / 2 - 0.5, h / 2 - 0.5, tuple(distortion))
        super().__init__(raw, crop_edge, list(out_hw) if out_hw else None)
        self.root = root
        self.timestamps = np.arange(n) / 10.0
        self.z = z
        self.loads: list[int] = []

    def _load(self, i):
        self.loads.append(i)
        h, w = self.raw_camera.height, self.raw_camera.width
        return np.zeros((h, w, 3), np.uint8), np.full((h, w), self.z, np.float32)


def random_events(n, h, w, seed=0, t0=3e-7, span=0.5):
    rng = np.random.default_rng(seed)
    t = t0 + np.sort(rng.integers(0, int(span * 1e6), n)) * 1e-6
    return Events(rng.integers(0, w, n), rng.integers(0, h, n), t, rng.choice([-1, 1], n), h, w)


# --------------------------------------------------------------------------- lens math


def test_distortion_models_match_opencv():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.6, 0.6, (200, 2))
    pts = np.concatenate([xy, np.ones((200, 1))], 1)
    K = np.eye(3)
    for coeffs in ([-0.2, 0.05, 0.001, -0.002], [-0.2, 0.05, 0.001, -0.002, 0.01],
                   [-0.22, 0.06, 0.0, 0.0, -0.01, 0.04, -0.01, 0.005]):
        ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, np.asarray(coeffs))
        np.testing.assert_allclose(distort_normalized(xy, "radtan", coeffs), ref.reshape(-1, 2), atol=1e-12)
        np.testing.assert_allclose(distort_normalized(xy, "plumb_bob", coeffs), ref.reshape(-1, 2),
                                   atol=1e-12)
    k4 = np.array([0.05, -0.01, 0.002, -0.0005])
    ref, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, k4)
    np.testing.assert_allclose(distort_normalized(xy, "equidistant", k4), ref.reshape(-1, 2), atol=1e-12)
    np.testing.assert_array_equal(distort_normalized(xy, "equidistant", []), xy)
    cam = PinholeCamera(48, 64, 40.0, 41.0, 31.5, 23.5, (0.05, -0.01, 0.002, -0.0005))
    uv, z = project_distorted(cam, "equidistant", np.array([[0.0, 0.0, 2.0], [1.0, 0.0, -1.0]]))
    np.testing.assert_allclose(uv[0], [31.5, 23.5])
    assert np.isnan(uv[1]).all() and z[1] == -1.0


def test_equidistant_rays_reproject_to_their_pixels():
    from evennicer.events.rpg_export import distorted_ray_directions

    cam = PinholeCamera(48, 64, 40.0, 41.0, 31.5, 23.5, (0.05, -0.01, 0.002, -0.0005))
    d = distorted_ray_directions(cam, 1, "equidistant")[0]
    uv, _ = cv2.fisheye.projectPoints(d.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K,
                                      np.asarray(cam.distortion))
    v, u = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(uv.reshape(-1, 2), np.stack([u.ravel(), v.ravel()], 1), atol=1e-6)


# --------------------------------------------------------------------------- config


def test_event_camera_config_errors_name_the_key_and_file(tmp_path):
    for sets, match in (
            (["event_camera.fx=30"], r"--set: event_camera.fx: expected height, width, fx, fy, cx and cy "
                                     r"set together \(missing: height, width, fy, cx, cy\)"),
            (["event_camera.distortion=[0.1, 0.2, 0.3]"], r"event_camera.distortion: expected 0, 4, 5 "
                                                          r"or 8 coefficients for radtan, got 3"),
            (["event_camera.distortion_model=equidistant", "event_camera.distortion=[0.1,0,0,0,0]"],
             r"expected 0 or 4 coefficients for equidistant"),
            (["event_camera.T_rgb_event=[[1,0,0],[0,1,0],[0,0,1]]"], r"a 4x4 matrix"),
            (["event_camera.T_rgb_event=[[1,0,0,0],[0,1,0,0],[0,0,-1,0],[0,0,0,1]]"], r"det -1"),
            (["event_camera.hot_pixels=[[1, 2, 3]]"], r"\[x, y\] pairs"),
            (["event_camera.warp_depth=mesh"], r"expected one of rgbd, plane"),
            (["event_camera.hot_pixel_factor=0.5"], r"expected a value >= 1.0")):
        with pytest.raises(ConfigError, match=match):
            load_config(None, sets)
    cfg = tmp_path / "run.yaml"
    cfg.write_text("event_camera:\n  T_rgb_event: [[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n")
    with pytest.raises(ConfigError, match=rf"^{cfg.resolve()}: event_camera.T_rgb_event: expected a rigid"):
        load_config(cfg)


def test_calib_file_fills_the_keys_not_set_elsewhere(tmp_path):
    calib = tmp_path / "rig.yaml"
    calib.write_text("event_camera:\n  height: 30\n  width: 40\n  fx: 20.0\n  fy: 21.0\n  cx: 19.5\n"
                     "  cy: 14.5\n  distortion: [-0.1, 0.01, 0, 0, 0]\n  time_offset: 0.01\n")
    ec = load_config(None, [f"event_camera.calib={calib}", "event_camera.time_offset=-0.02"]).event_camera
    assert ec.calib is None  # consumed: the resolved config (a run's config.yaml) holds the values
    assert (ec.height, ec.width, ec.fx, ec.cy) == (30, 40, 20.0, 14.5)
    assert ec.distortion == [-0.1, 0.01, 0, 0, 0] and ec.time_offset == -0.02  # --set wins
    run = tmp_path / "run.yaml"  # a run config naming it
    run.write_text(f"event_camera:\n  calib: {calib}\n  fx: 22.0\n")
    assert load_config(run).event_camera.fx == 22.0
    calib.write_text("event_camera:\n  height: 30\n")  # incomplete: the error names the calib file
    with pytest.raises(ConfigError, match=rf"^{calib}: event_camera.height: expected height, width"):
        load_config(None, [f"event_camera.calib={calib}"])
    calib.write_text("camera:\n  fx: 3\n")
    with pytest.raises(ConfigError, match=r"expected one section, event_camera"):
        load_config(None, [f"event_camera.calib={calib}"])
    with pytest.raises(ConfigError, match=r"^--set: event_camera.calib: no such file"):
        load_config(None, [f"event_camera.calib={tmp_path / 'none.yaml'}"])


# --------------------------------------------------------------------------- pure rig functions


def test_hot_pixel_mask_and_drop():
    c = np.array([[0, 2, 3], [2, 100, 0]])
    np.testing.assert_array_equal(hot_pixel_mask(c, 10.0), [[False, False, False], [False, True, False]])
    assert not hot_pixel_mask(np.zeros((2, 2)), 2.0).any()
    ev = Events([0, 1, 1, 2, 1], [0, 1, 1, 0, 0], [0.1, 0.2, 0.3, 0.4, 0.5], [1, 1, -1, 1, 1], 2, 3)
    rig = rig_from_config(EventCameraConfig(height=2, width=3, fx=1.0, fy=1.0, cx=1.0, cy=0.5,
                                            hot_pixels=[[2, 0]]), PinholeCamera(2, 3, 1, 1, 1, 0.5))
    kept, n = drop_hot_pixels(ev, rig)
    assert n == 1 and kept.x.tolist() == [0, 1, 1, 1]
    rig2 = rig_from_config(EventCameraConfig(hot_pixel_factor=1.5), PinholeCamera(2, 3, 1, 1, 1, 0.5))
    kept, n = drop_hot_pixels(ev, rig2)  # pixel (1, 1) has 2 events, the median of active pixels 1
    assert n == 1 and kept.t.tolist() == [0.1, 0.4, 0.5]


def test_warp_shifts_by_the_parallax_f_b_over_z():
    """An event camera b to the right (T_rgb_event translation +b x) sees a point at depth z
    f b / z pixels further left; the warp samples it there."""
    grid = PinholeCamera(20, 30, 40.0, 40.0, 14.5, 9.5)
    T = np.eye(4)
    T[0, 3] = 0.1
    rig = rig_from_config(EventCameraConfig(T_rgb_event=T.tolist()), grid)
    assert not rig.colocated
    u, v = grid_to_event_pixels(grid, np.full((20, 30), 2.0), rig)
    np.testing.assert_allclose(u[0], np.arange(30)[None, :] - 40.0 * 0.1 / 2.0 + 0 * v[0], atol=1e-9)
    np.testing.assert_allclose(v[0], np.arange(20)[:, None] + 0 * u[0], atol=1e-9)
    counts = np.random.default_rng(1).integers(0, 5, (2, 20, 30))
    warp = GridWarp(grid, rig, np.full((20, 30), 2.0))
    out = warp(counts)
    assert out.dtype == np.float32 and warp.k == 1
    np.testing.assert_array_equal(out[:, :, 2:], counts[:, :, :-2])  # 2 px shift
    np.testing.assert_array_equal(out[:, :, :2], 0)
    assert warp.coverage[:, 2:].all() and not warp.coverage[:, :2].any()
    # a finer event camera: k x k sub-pixel points, a mean of counts (not a sum)
    fine = rig_from_config(EventCameraConfig(height=40, width=60, fx=80.0, fy=80.0, cx=29.5, cy=19.5), grid)
    w2 = GridWarp(grid, fine, np.full((20, 30), 2.0))
    assert w2.k == 2
    np.testing.assert_allclose(w2(np.ones((2, 40, 60))), 1.0)


# --------------------------------------------------------------------------- attach_events


def test_default_rig_gives_todays_event_images_bit_for_bit(tmp_path):
    """The co-located defaults take the frames' own steps (undistortion, crop, resize) exactly as
    before rigs existed, and so does a rig config with only read-side keys changed."""
    path = write_events_h5(tmp_path / "events.h5", random_events(20000, 12, 16, seed=3), 12, 16)
    ev = read_events(path)  # whole microseconds, as the reader gives them
    dist = (-0.1, 0.02, 0.001, 0.0, 0.0)
    for kw in ({}, {"distortion": dist, "crop_edge": 1, "out_hw": (5, 7)}):
        base = attach_events(DepthDataset(tmp_path, **kw), path)
        ds = attach_events(DepthDataset(tmp_path, **kw), path, rig=EventCameraConfig(), rgbd_every=5)
        ref = DepthDataset(tmp_path, **kw)
        for i in range(1, 6):
            want = ref.prepare_events(integrate(ev.x, ev.y, ev.t, ev.p, ref.timestamps[i - 1],
                                                ref.timestamps[i], 12, 16, right=True))
            got = ds.event_source(i)
            assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
            assert base.event_source(i).tobytes() == want.tobytes()
        assert ds.event_coverage(3) is None and not ds.loads  # no depth read
        wp = attach_events(DepthDataset(tmp_path, **kw), path, rig=EventCameraConfig(warp_depth="plane"))
        assert wp.event_source(3).tobytes() == base.event_source(3).tobytes()


def test_time_offset_moves_the_event_clock(tmp_path):
    """Events stamped on a clock 10 ms behind the frames' (t_event = t_rgb - 0.01), read with
    time_offset 0.01, give the images of the unshifted stream; without it they differ."""
    ev = random_events(20000, 12, 16, seed=4, t0=0.02)
    shifted = Events(ev.x, ev.y, ev.t - 0.01, ev.p, 12, 16)
    p0 = write_events_h5(tmp_path / "rgb_clock.h5", ev, 12, 16)
    p1 = write_events_h5(tmp_path / "event_clock.h5", shifted, 12, 16)
    ref = attach_events(DepthDataset(tmp_path), p0)
    ds = attach_events(DepthDataset(tmp_path), p1, rig=EventCameraConfig(time_offset=0.01))
    off = attach_events(DepthDataset(tmp_path), p1)
    for i in range(1, 6):
        np.testing.assert_array_equal(ds.event_source(i), ref.event_source(i))
    assert any(not np.array_equal(off.event_source(i), ref.event_source(i)) for i in range(1, 6))
    # the coverage check works on the frames' clock: a 100 s offset is fine when stated
    far = write_events_h5(tmp_path / "far.h5", Events(ev.x, ev.y, ev.t + 100.0, ev.p, 12, 16), 12, 16)
    with pytest.raises(DataError, match="event_camera.time_offset moves the event clock"):
        check_event_source(attach_events(DepthDataset(tmp_path), far))
    lines = check_event_source(attach_events(DepthDataset(tmp_path), far,
                                             rig=EventCameraConfig(time_offset=-100.0)))
    assert "event clock: -100.000000 s (event_camera.time_offset)" in lines


def test_offset_camera_reads_depth_of_the_last_rgbd_frame_only(tmp_path):
    ev = random_events(5000, 24, 32, seed=5)
    path = write_events_h5(tmp_path / "ev.h5", ev, 24, 32)
    T = np.eye(4)
    T[0, 3] = 0.04
    rig = EventCameraConfig(height=24, width=32, fx=12.0, fy=12.0, cx=15.5, cy=11.5, T_rgb_event=T.tolist())
    ds = attach_events(DepthDataset(tmp_path), path, rig=rig, rgbd_every=3)
    for i in range(1, 6):
        assert ds.event_source(i).shape == (2, 12, 16)
    assert sorted(set(ds.loads)) == [0, 3]  # frames 1, 2 warp with frame 0's depth, 4, 5 with 3's
    assert ds.event_coverage(4).shape == (12, 16)
    with pytest.raises(DataError, match=r"events from a 32x24 sensor, the frames are 16x12"):
        attach_events(DepthDataset(tmp_path), _bag(tmp_path, ev))
    with pytest.raises(DataError, match=r"event_camera.width/height say 16x8"):
        attach_events(DepthDataset(tmp_path), _bag(tmp_path, ev),
                      rig=EventCameraConfig(height=8, width=16, fx=6.0, fy=6.0, cx=7.5, cy=3.5))


def _bag(tmp_path, ev):
    from evennicer.events import bags

    path = tmp_path / "ev.bag"
    if not path.exists():
        with bags.BagWriter(path) as w:
            w.events("/dvs/events", ev, int(ev.height), int(ev.width))
    return path


def test_a_rig_is_refused_for_stored_event_images(tmp_path):
    from evennicer.events import write_event_images_h5

    write_event_images_h5(tmp_path / "events" / "event_images.h5", np.zeros((6, 2, 12, 16), np.int32),
                          np.arange(6) / 10.0)
    attach_events(DepthDataset(tmp_path), rig=EventCameraConfig())
    with pytest.raises(ConfigError, match=r"a rig applies to a raw event stream"):
        attach_events(DepthDataset(tmp_path), rig=EventCameraConfig(time_offset=0.01))


# --------------------------------------------------------------------------- simulated rig, end to end




def test_offset_camera_simulated_and_read_back_agrees_with_the_colocated_one(tmp_path, capsys):
    """`evennicer events SCENE --set event_camera...`: an event camera 4 cm to the side, rotated
    2 degrees, 80x60 against 64x48, f 1.125x, radtan distortion, a 10 ms clock offset, written as
    events.h5 + rig.yaml; read back through the rig model its event images on the RGB grid agree
    with the co-located simulation's (event mass within 3 %, blurred correlation as good as the
    same lens without offset gives), and ignoring the calibration is clearly worse."""
    from evennicer.cli.main import main
    from evennicer.config import SimulatorConfig
    from evennicer.data import synth
    from evennicer.events import EventImages, simulate_dataset

    b = slam_toy.load_benchmark("rig")
    scene = synth.generate(synth.BARE, tmp_path / "scene", frames=15, width=64, height=48, progress=False,
                           supersample=2, speed=2.0)
    sim = ["--set", "simulator.c_pos=0.05", "--set", "simulator.c_neg=0.05"]
    simulate_dataset(scene, SimulatorConfig(c_pos=0.05, c_neg=0.05), upsample=8, progress=False)
    sets = b.rig_overrides(64, 48, synth.default_camera(64, 48).fx)
    args = ["events", str(scene), "--upsample", "8", "--json", "--bag", str(tmp_path / "rig.bag"), *sim]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    out = scene / "events_rig"
    assert res["out"] == str(out) and (res["width"], res["height"]) == (80, 60)
    assert sorted(p.name for p in out.iterdir()) == ["events.h5", "preview.png", "rig.yaml"]
    ev = read_events(out / "events.h5")
    assert (ev.width, ev.height) == (80, 60) and len(ev) == res["events"] > 1000
    assert ev.t[0] > 0.01  # on the event clock: t_rgb + 10 ms
    ec = load_config(None, [f"event_camera.calib={out / 'rig.yaml'}"]).event_camera
    assert ec == load_config(None, sets).event_camera and ec.calib is None  # consumed at load
    truth = EventImages(scene / "events" / "event_images.h5")
    truth = [truth[i] for i in range(1, 15)]
    calib = [f"event_camera.calib={out / 'rig.yaml'}"]
    cal, masks = b.read_variant(scene, out / "events.h5", calib, rgbd_every=5)
    assert np.mean([m.mean() for m in masks]) > 0.95  # its wider lens sees nearly every frame pixel
    mass, corr = b.agreement(truth, cal, masks)
    assert 0.97 < mass < 1.03 and corr > 0.65
    eye = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"
    for extra in (["event_camera.distortion=[]"], [f"event_camera.T_rgb_event={eye}"]):
        _, c_bad = b.agreement(truth, b.read_variant(scene, out / "events.h5", calib + extra)[0], masks)
        assert c_bad < corr - 0.15
    naive = ["event_camera.height=60", "event_camera.width=80", "event_camera.fx=40.0",
             "event_camera.fy=40.0", "event_camera.cx=39.5", "event_camera.cy=29.5",
             "event_camera.distortion=[]"]
    _, c_naive = b.agreement(truth, b.read_variant(scene, out / "events.h5", naive)[0], masks)
    assert c_naive < 0.3
    # the run's check of the stream logs the clock offset; the bag holds the same stream
    ds_lines = check_event_source(attach_events(_synthetic(scene), out / "events.h5", rig=ec))
    assert "event clock: -0.010000 s (event_camera.time_offset)" in ds_lines
    via_bag = attach_events(_synthetic(scene), tmp_path / "rig.bag", rig=ec, rgbd_every=5)
    for i in (1, 7, 14):
        np.testing.assert_array_equal(via_bag.event_source(i), cal[i - 1])


def _synthetic(scene):
    from evennicer.config import CameraConfig, DataConfig
    from evennicer.data import SyntheticDataset

    return SyntheticDataset(CameraConfig(), DataConfig(dataset="synthetic", path=str(scene)))


def test_offset_camera_simulation_errors_are_one_line(tmp_path):
    from evennicer.config import SimulatorConfig
    from evennicer.data import synth
    from evennicer.events import simulate_dataset

    scene = synth.generate(synth.BARE, tmp_path / "scene", frames=3, width=32, height=24, progress=False,
                           supersample=1)
    rig = EventCameraConfig(time_offset=0.01)  # the event clock would start below 0
    with pytest.raises(DataError, match=r"event_camera.time_offset=0.01: the event camera's clock"):
        simulate_dataset(scene, SimulatorConfig(), upsample=2, progress=False, rig=rig)
    for kw, match in (({"mode": "pairs"}, "--mode pairs: not with an offset event camera"),
                      ({"png": True}, "--png: not with"),
                      ({"source": "frames"}, "needs a synthetic scene")):
        with pytest.raises(DataError, match=match):
            simulate_dataset(scene, SimulatorConfig(), progress=False,
                             rig=EventCameraConfig(time_offset=-0.01), **kw)
    assert not (scene / "events_rig").exists()
    # read-side keys alone simulate the co-located camera as before
    simulate_dataset(scene, SimulatorConfig(), upsample=2, progress=False,
                     rig=EventCameraConfig(hot_pixel_factor=10.0))
    assert (scene / "events" / "event_images.h5").is_file()


# --------------------------------------------------------------------------- the shipped example


def test_shipped_rig_example_sets_every_key_and_is_the_readmes(tmp_path):
    """configs/rig/example.yaml (a DAVIS346 beside a D435) loads, sets every event_camera key
    itself, is an offset camera that sees the whole frame grid at 2 m (its 68-degree lens is
    wider than the colour camera's 55), and the README's YAML block is the same config."""
    import dataclasses

    import yaml

    from evennicer.config.loader import BUNDLED
    from evennicer.data.frame import Dataset as _D

    cfg = load_config("rig/example")
    own = yaml.safe_load((BUNDLED / "rig" / "example.yaml").read_text())
    assert sorted(own["event_camera"]) == sorted(f.name for f in dataclasses.fields(EventCameraConfig))
    ec = cfg.event_camera
    assert (ec.width, ec.height, ec.time_offset, cfg.events.enabled) == (346, 260, -0.004, True)
    c = cfg.camera
    raw = PinholeCamera(c.height, c.width, c.fx, c.fy, c.cx, c.cy, tuple(c.distortion))
    rig = rig_from_config(ec, raw)
    assert not rig.colocated and rig.hot_pixel_factor == 20.0 and len(rig.hot_pixels) == 2
    grid = _D(raw, c.crop_edge, c.resize).camera  # the frames as the run sees them, 320x240
    warp = GridWarp(grid, rig, np.full((grid.height, grid.width), 2.0))
    assert warp.coverage.mean() > 0.99
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    part = readme[readme.index("### Your own event camera + RGB-D rig"):]
    block = part[part.index("```yaml\n") + 8:part.index("```\n", part.index("```yaml\n") + 8)]
    (tmp_path / "mine.yaml").write_text("\n".join(line[3:] for line in block.splitlines()))
    assert load_config(tmp_path / "mine.yaml") == cfg
