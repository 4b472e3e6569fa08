"""Synthetic scenes (``evennicer.data.synth``): geometry, depth, colours, trajectories, files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c
import pytest
import trimesh

from evennicer.cli.main import main as cli_main
from evennicer.config import CameraConfig, DataConfig
from evennicer.data import SyntheticDataset
from evennicer.data.synth import (
    PRESETS,
    Scene,
    bare_spec,
    build_scene,
    build_spec,
    default_camera,
    generate,
    load_scene,
    motion_stats,
)
from evennicer.errors import DataError, RunError
from evennicer.geometry import PinholeCamera, backproject

W, H, N = 64, 48, 10


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "office4"
    return generate("office4", out, frames=N, width=W, height=H, seed=3, preview=True, progress=False)


# ---------------------------------------------------------------- presets and meshes


def test_presets_are_eight_and_deterministic():
    assert PRESETS == ("room0", "room1", "room2", "office0", "office1", "office2", "office3", "office4")
    a, b = build_spec("room1", 5), build_spec("room1", 5)
    assert json.dumps(a) == json.dumps(b)
    assert json.dumps(build_spec("room1", 6)) != json.dumps(a)
    assert json.dumps(build_spec("room2", 5)) != json.dumps(a)


def test_a_crowded_draw_still_has_five_objects(monkeypatch):
    from evennicer.data.synth import presets

    par = dict(presets.PRESET_PARAMS["office4"], objects=(1, 2))
    monkeypatch.setitem(presets.PRESET_PARAMS, "office4", par)
    assert min(len(build_spec("office4", s)["objects"]) for s in range(6)) >= 5


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_generates(name, tmp_path):
    out = generate(name, tmp_path / name, frames=40, width=16, height=12, seed=1, progress=False)
    assert len(list((out / "results").glob("frame*.jpg"))) == 40
    scene = load_scene(out)
    Wr, Dr, Hr = scene.room
    assert 4.0 <= Wr <= 8.0 and 4.0 <= Dr <= 8.0 and 2.5 <= Hr <= 3.0
    assert 5 <= len(scene.spec["objects"]) <= 15
    kinds = {p["kind"] for p in scene.spec["primitives"]}
    assert {"room", "box"} <= kinds
    # the camera stays inside, clear of every surface, and sees the room at a sensible distance
    c = scene.trajectory.centres(np.linspace(0, scene.timestamps[-1], 200))
    assert scene.distance(c).min() >= 0.3
    assert not scene.inside_objects(c).any()
    cam = PinholeCamera(24, 32, 16.0, 16.0, 15.5, 11.5)
    rgb, depth = scene.render(scene.pose_at(scene.timestamps[-1]), cam, supersample=1)
    assert depth.min() > 0.05 and depth.max() < 10.0  # representable in a uint16 PNG at 6553.5
    assert rgb.std() > 0.02


def test_parts_are_watertight():
    scene = Scene(build_spec("room2", 0))
    kinds = set()
    for (v, f), prim in zip(scene.part_meshes(), scene.spec["primitives"]):
        m = trimesh.Trimesh(v, f, process=False)
        assert m.is_watertight, prim["name"]
        assert m.is_winding_consistent, prim["name"]
        vol = np.prod(prim["size"])
        if prim["kind"] == "box":
            assert m.volume == pytest.approx(vol, rel=1e-6)
        elif prim["kind"] == "room":
            assert m.volume == pytest.approx(-vol, rel=1e-6)  # faces inwards
        else:
            assert m.volume > 0  # outward normals
        kinds.add(prim["kind"])
    assert {"room", "box", "cylinder"} <= kinds


# ---------------------------------------------------------------- rendering


def _ray_plane_depth(cam: PinholeCamera, c2w: np.ndarray, room) -> np.ndarray:
    """Independent z-depth in an empty box room: nearest positive ray-plane intersection."""
    Wr, Dr, Hr = room
    v, u = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    d = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1).reshape(-1, 3)
    dw = np.einsum("ij,nj->ni", c2w[:3, :3], d)
    o = c2w[:3, 3]
    best = np.full(len(dw), np.inf)
    for axis, lo, hi in ((0, -Wr / 2, Wr / 2), (1, -Dr / 2, Dr / 2), (2, 0.0, Hr)):
        for plane in (lo, hi):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (plane - o[axis]) / dw[:, axis]
            t[~(t > 0)] = np.inf
            best = np.minimum(best, t)
    return best.reshape(cam.height, cam.width)


def test_depth_is_z_depth_in_a_bare_room():
    scene = Scene(bare_spec(size=(4.4, 3.6, 2.7)))
    cam = PinholeCamera(H, W, 40.0, 38.0, 31.2, 24.7)  # off-centre principal point on purpose
    rng = np.random.default_rng(0)
    from evennicer.data.synth.trajectory import look_at

    for _ in range(4):
        p = rng.uniform([-1.5, -1.2, 0.6], [1.5, 1.2, 2.1], (1, 3))
        g = rng.uniform([-2, -1.8, 0], [2, 1.8, 2.7], (1, 3))
        c2w = look_at(p, g, rng.uniform(-0.5, 0.5, 1))[0]
        for k in (1, 2, 3):
            _, depth = scene.render(c2w, cam, supersample=k)
            ref = _ray_plane_depth(cam, c2w, scene.room)
            np.testing.assert_allclose(depth, ref, atol=2e-5 * ref.max(), rtol=0)


def test_same_surface_point_same_colour_from_two_poses():
    scene = build_scene("room0", seed=2, frames=90)
    cam = PinholeCamera(H, W, 32.0, 32.0, 31.5, 23.5)
    A, B = scene.pose_at(0.0), scene.pose_at(2.5)
    assert np.linalg.norm(A[:3, 3] - B[:3, 3]) > 0.5
    rgb_a, depth_a = scene.render(A, cam, supersample=1)
    v, u = np.mgrid[2:H:5, 3:W:5].reshape(2, -1)
    z = depth_a[v, u].astype(np.float64)
    Xc = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], -1)
    X = Xc @ A[:3, :3].T + A[:3, 3]
    diffs = []
    for x, ca in zip(X, rgb_a[v, u]):
        pc = B[:3, :3].T @ (x - B[:3, 3])
        if pc[2] < 0.2:
            continue
        # a one-pixel camera whose pixel-centre ray goes exactly through x
        one = PinholeCamera(1, 1, 50.0, 50.0, -50.0 * pc[0] / pc[2], -50.0 * pc[1] / pc[2])
        cb, db = scene.render(B, one, supersample=1)
        if abs(float(db[0, 0]) - pc[2]) > 1e-3:  # occluded from B
            continue
        diffs.append(np.abs(cb[0, 0] - ca).max())
    diffs = np.asarray(diffs)
    assert len(diffs) > 30
    assert np.median(diffs) < 1e-3
    assert np.mean(diffs < 1e-2) > 0.95  # a hit exactly on a painted edge may flip a few


def test_textures_give_image_gradients():
    scene = build_scene("office1", seed=0, frames=30, width=160, height=90)
    rgb, _ = scene.render(scene.pose_at(0.5), supersample=2)
    g = rgb.mean(-1)
    grad = np.hypot(np.diff(g, axis=1)[:-1], np.diff(g, axis=0)[:, :-1])
    assert np.mean(grad > 0.01) > 0.25  # a quarter of the pixels carry a gradient > 1 %


def test_render_is_antialiased_mean_of_subsamples():
    scene = Scene(bare_spec())
    cam = default_camera(W, H)
    c2w = np.eye(4)
    c2w[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]]).T  # look along +x, z up
    c2w[:3, 3] = [0, 0, 1.2]
    rgb1, d1 = scene.render(c2w, cam, supersample=1)
    rgb3, d3 = scene.render(c2w, cam, supersample=3)
    np.testing.assert_array_equal(d1, d3)  # depth from the pixel centre either way
    assert not np.allclose(rgb1, rgb3)
    assert np.abs(rgb1 - rgb3).mean() < 0.05


# ---------------------------------------------------------------- trajectories


def test_trajectory_is_c2_and_replica_like():
    scene = build_scene("room1", seed=4, frames=150)
    traj = scene.trajectory
    h = 1e-4
    for tk in traj.times[2:-2:3]:
        acc = []
        for t0 in (tk - 3 * h, tk + 3 * h):
            p = traj.pose_at(np.array([t0 - h, t0, t0 + h]))
            acc.append((p[2] - 2 * p[1] + p[0]) / h**2)
        assert np.abs(acc[0] - acc[1]).max() < 0.05  # acceleration of the whole pose is continuous
    poses = scene.pose_at(scene.timestamps)
    st = motion_stats(poses)
    assert 0.007 < st["mean_translation_per_frame_m"] < 0.013
    assert 0.05 < st["mean_rotation_per_frame_deg"] < 1.0
    R = poses[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)


@pytest.mark.parametrize("kw", [{"fast": True}, {"speed": 1.7}])
def test_fast_or_speed_gives_five_cm_every_fifth_frame(kw):
    scene = build_scene("office0", seed=1, frames=90, **kw)
    st = motion_stats(scene.pose_at(scene.timestamps))
    assert st["min_translation_5_frames_m"] >= 0.05
    factor = 4.0 if kw.get("fast") else kw["speed"]
    assert st["mean_translation_per_frame_m"] == pytest.approx(0.01 * factor, rel=0.1)
    t = np.linspace(0, scene.timestamps[-1], 400)
    assert scene.distance(scene.trajectory.centres(t)).min() >= 0.3


# ---------------------------------------------------------------- files


def test_output_layout_and_meta(tiny):
    res = tiny / "results"
    assert sorted(p.name for p in res.glob("frame*.jpg")) == [f"frame{i:06d}.jpg" for i in range(N)]
    assert len(list(res.glob("depth*.png"))) == N
    for name in ("traj.txt", "mesh.ply", "camera.yaml", "meta.json", "preview.png"):
        assert (tiny / name).is_file(), name
    meta = json.loads((tiny / "meta.json").read_text())
    for key in ("preset", "seed", "generator_version", "fps", "timestamps", "n_frames", "width",
                "height", "speed", "fast", "bound", "room"):
        assert key in meta, key
    assert meta["preset"] == "office4" and meta["seed"] == 3 and meta["fps"] == 30.0
    np.testing.assert_allclose(meta["timestamps"], np.arange(N) / 30.0)
    assert not list(tiny.parent.glob(".office4.*"))  # no temporary folder left behind
    mesh = o3d.io.read_triangle_mesh(str(tiny / "mesh.ply"))
    assert mesh.has_vertex_colors() and len(mesh.triangles) > 1000
    lo, hi = mesh.get_min_bound(), mesh.get_max_bound()
    b = np.asarray(meta["bound"])
    assert np.all(lo >= b[:, 0]) and np.all(hi <= b[:, 1])


def test_reader_reads_intrinsics_poses_and_images(tiny):
    ds = SyntheticDataset(CameraConfig(), DataConfig(dataset="synthetic", path=str(tiny)))
    assert len(ds) == N
    assert ds.camera == default_camera(W, H)
    assert ds.camera.fx == pytest.approx(600.0 * W / 1200)
    scene = load_scene(tiny)
    np.testing.assert_allclose(ds.poses, scene.pose_at(ds.timestamps), atol=1e-8)
    np.testing.assert_allclose(ds.timestamps, np.arange(N) / 30.0)
    f = ds[N - 1]
    rgb, depth = scene.render(f.c2w, ds.camera, supersample=2)
    assert np.abs(f.rgb - rgb).mean() < 0.02  # JPEG q95
    assert np.abs(f.depth - depth).max() < 1.0 / 6553.5
    assert ds.bound == scene.bound


def test_backprojected_depth_lands_on_gt_mesh(tiny):
    ds = SyntheticDataset(CameraConfig(), DataConfig(dataset="synthetic", path=str(tiny)))
    mesh = o3d.t.geometry.TriangleMesh.from_legacy(o3d.io.read_triangle_mesh(str(tiny / "mesh.ply")))
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(mesh)
    errs = []
    for i in (0, N // 2, N - 1):
        f = ds[i]
        pts = backproject(ds.camera, f.depth, f.c2w)
        assert len(pts) == W * H
        errs.append(rc.compute_distance(o3c.Tensor(pts.astype(np.float32))).numpy())
    errs = np.concatenate(errs)
    assert np.median(errs) < 1e-3
    assert np.quantile(errs, 0.99) < 2e-3


def test_load_scene_rebuilds_exactly(tiny):
    a = build_scene("office4", 3, frames=N, width=W, height=H)
    b = load_scene(tiny)
    ts = np.linspace(0, b.timestamps[-1], 7) + 0.0123
    np.testing.assert_array_equal(a.pose_at(ts), b.pose_at(ts))
    ra, da = a.render(a.pose_at(0.1), supersample=2)
    rb, db = b.render(b.pose_at(0.1), supersample=2)
    np.testing.assert_array_equal(da, db)
    np.testing.assert_array_equal(ra, rb)
    assert b.camera == default_camera(W, H) and b.pose_at(0.2).shape == (4, 4)


def test_load_scene_refuses_another_generator_version(tiny, tmp_path):
    import shutil

    d = tmp_path / "old"
    shutil.copytree(tiny, d)
    meta = json.loads((d / "meta.json").read_text())
    meta["generator_version"] = "0"
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="generator_version"):
        load_scene(d)


def test_existing_output_needs_force(tiny, tmp_path, capsys):
    before = sorted(p.name for p in tiny.iterdir())
    with pytest.raises(RunError, match="--force"):
        generate("office4", tiny, frames=3, width=16, height=12)
    assert sorted(p.name for p in tiny.iterdir()) == before
    rc = cli_main(["synth", "office4", "--out", str(tiny), "--frames", "3", "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert "--force" in err and len(err.splitlines()) == 1
    assert cli_main(["synth", "nosuchroom", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert not (tmp_path / "x").exists()


def test_cli_force_replaces_and_interrupt_leaves_nothing(tmp_path, monkeypatch):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "old.txt").write_text("x")
    rc = cli_main(["synth", "room1", "--out", str(out), "--frames", "3", "--width", "16", "--height", "12",
                   "--force", "--quiet"])
    assert rc == 0 and not (out / "old.txt").exists() and (out / "meta.json").is_file()

    calls = {"n": 0}
    real = Scene.render

    def boom(self, *a, **k):
        calls["n"] += 1
        if calls["n"] > 2:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(Scene, "render", boom)
    with pytest.raises(KeyboardInterrupt):
        generate("room1", tmp_path / "half", frames=5, width=16, height=12, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_bad_arguments_are_one_line_errors(tmp_path):
    with pytest.raises(DataError, match="frames"):
        generate("room0", tmp_path / "a", frames=0)
    with pytest.raises(DataError, match="seed"):
        build_scene("room0", -1, frames=2)
    with pytest.raises(DataError, match="unknown scene"):
        generate("kitchen", tmp_path / "b", frames=2)
    with pytest.raises(DataError, match="meta.json"):
        load_scene(tmp_path)
