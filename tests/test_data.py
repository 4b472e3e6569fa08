import subprocess
import sys

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evennicer.config import CameraConfig, DataConfig, load_config
from evennicer.data import ReplicaDataset, SparseRGBD, TUMDataset, open_dataset
from evennicer.data.io import read_tum_trajectory, write_tum_trajectory
from evennicer.errors import DataError

FR1 = dict(height=480, width=640, fx=517.3, fy=516.5, cx=318.6, cy=255.3,
           distortion=[0.2624, -0.9531, -0.0054, 0.0026, 1.1633], png_depth_scale=5000.0)


def distort(u, v):
    """Independent Brown-Conrady forward model: undistorted pixel -> raw pixel."""
    k1, k2, p1, p2, k3 = FR1["distortion"]
    x = (u - FR1["cx"]) / FR1["fx"]
    y = (v - FR1["cy"]) / FR1["fy"]
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd * FR1["fx"] + FR1["cx"], yd * FR1["fy"] + FR1["cy"]


def test_tum_reader_real_slice(tum_slice):
    ds = TUMDataset(CameraConfig(**FR1), DataConfig(dataset="tum", path=str(tum_slice)))
    assert len(ds) == 12
    rgb_lines = [l.split() for l in (tum_slice / "rgb.txt").read_text().splitlines() if not l.startswith("#")]
    depth_lines = [l.split() for l in (tum_slice / "depth.txt").read_text().splitlines()
                   if not l.startswith("#")]
    f = ds[3]
    assert f.timestamp == pytest.approx(float(rgb_lines[3][0]))
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.float32
    assert f.depth.dtype == np.float32
    raw = cv2.imread(str(tum_slice / depth_lines[3][1]), cv2.IMREAD_UNCHANGED).astype(np.float64) / 5000
    checked = 0
    for u, v in [(320, 240), (100, 100), (500, 380), (200, 300), (450, 150)]:
        su, sv = distort(u, v)
        ref = raw[int(round(sv)), int(round(su))]
        if ref > 0:
            assert f.depth[v, u] == pytest.approx(ref, abs=1e-6)
            checked += 1
    assert checked >= 3
    assert 0.3 < np.median(f.depth[f.depth > 0]) < 5.0  # metres
    # pose: nearest ground-truth row in time, TUM quaternion scalar-last
    gt = np.array([[float(x) for x in l.split()] for l in (tum_slice / "groundtruth.txt").read_text()
                   .splitlines() if not l.startswith("#")])
    k = np.argmin(np.abs(gt[:, 0] - f.timestamp))
    assert abs(gt[k, 0] - f.timestamp) < 0.02
    assert np.allclose(f.c2w[:3, 3], gt[k, 1:4])
    assert np.allclose(f.c2w[:3, :3], Rotation.from_quat(gt[k, 4:8]).as_matrix())


def test_tum_bundled_config_loads_the_slice(tum_slice):
    cfg = load_config("tum/fr1_rpy", [f"data.path={tum_slice}"])
    ds = open_dataset(cfg.camera, cfg.data)
    assert ds.camera.width == 640 - 16 and ds[0].rgb.shape == (464, 624, 3)


def write_replica(root, n=4, h=12, w=16, bad_rows=False):
    (root / "results").mkdir(parents=True)
    rng = np.random.default_rng(0)
    poses = []
    for i in range(n):
        img = (rng.random((h, w, 3)) * 255).astype(np.uint8)
        cv2.imwrite(str(root / "results" / f"frame{i:06d}.jpg"), img)
        d = np.full((h, w), 1.5 + 0.1 * i)
        cv2.imwrite(str(root / "results" / f"depth{i:06d}.png"), np.round(d * 6553.5).astype(np.uint16))
        T = np.eye(4)
        T[:3, 3] = [0.1 * i, 0.0, 0.2]
        poses.append(T)
    rows = np.array(poses).reshape(n, 16)
    if bad_rows:
        rows = rows[: n - 1]
    np.savetxt(root / "traj.txt", rows)
    return np.array(poses)


def replica_cam(h=12, w=16):
    return CameraConfig(height=h, width=w, fx=10.0, fy=10.0, cx=7.5, cy=5.5)


def test_replica_reader(tmp_path):
    poses = write_replica(tmp_path / "scene")
    ds = ReplicaDataset(replica_cam(), DataConfig(dataset="replica", path=str(tmp_path / "scene")))
    assert len(ds) == 4
    f = ds[2]
    assert np.allclose(f.c2w, poses[2])
    assert f.depth == pytest.approx(np.full((12, 16), 1.7), abs=1e-4)
    assert f.timestamp == pytest.approx(2 / 30)
    ds2 = ReplicaDataset(replica_cam(), DataConfig(dataset="replica", path=str(tmp_path / "scene"),
                                                   start=1, stride=2))
    assert len(ds2) == 2 and np.allclose(ds2[1].c2w, poses[3])


def test_sparse_rgbd_hides_and_strict_raises(tmp_path):
    write_replica(tmp_path / "scene", n=4)
    ds = ReplicaDataset(replica_cam(), DataConfig(dataset="replica", path=str(tmp_path / "scene")))
    sp = SparseRGBD(ds, 3, strict=True)
    assert sp[0].has_rgbd and not sp[1].has_rgbd and sp[3].has_rgbd
    assert sp[1].c2w is not None
    with pytest.raises(AssertionError):
        sp.rgbd(2)


def test_bad_inputs(tmp_path):
    cfgd = DataConfig(dataset="replica", path=str(tmp_path / "missing"))
    with pytest.raises(DataError, match="dataset folder is missing"):
        ReplicaDataset(replica_cam(), cfgd)
    write_replica(tmp_path / "few", bad_rows=True)
    with pytest.raises(DataError, match=r"traj.txt: has 3 poses, expected at least 4"):
        ReplicaDataset(replica_cam(), DataConfig(dataset="replica", path=str(tmp_path / "few")))
    write_replica(tmp_path / "nan")
    lines = (tmp_path / "nan" / "traj.txt").read_text().splitlines()
    lines[1] = lines[1].replace(lines[1].split()[3], "nan", 1)
    (tmp_path / "nan" / "traj.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"traj.txt:2: pose contains NaN"):
        ReplicaDataset(replica_cam(), DataConfig(dataset="replica", path=str(tmp_path / "nan")))
    write_replica(tmp_path / "malformed")
    with open(tmp_path / "malformed" / "traj.txt", "a") as fh:
        fh.write("1 2 3\n")
    with pytest.raises(DataError, match=r"traj.txt:5: expected 16 numbers"):
        ReplicaDataset(replica_cam(), DataConfig(dataset="replica", path=str(tmp_path / "malformed")))
    write_replica(tmp_path / "size")
    cv2.imwrite(str(tmp_path / "size" / "results" / "depth000001.png"), np.zeros((5, 5), np.uint16))
    ds = ReplicaDataset(replica_cam(), DataConfig(dataset="replica", path=str(tmp_path / "size")))
    with pytest.raises(DataError, match=r"frame000001.jpg: RGB is 16x12 but depth is 5x5"):
        ds[1]
    (tmp_path / "size" / "results" / "frame000002.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(DataError, match="frame000002.jpg: cannot decode image"):
        ds[2]
    (tmp_path / "size" / "results" / "depth000003.png").unlink()
    with pytest.raises(DataError, match="depth000003.png: depth file is missing"):
        ds[3]


def test_tum_trajectory_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = Rotation.random(5, random_state=1).as_matrix()
    T[:, :3, 3] = rng.normal(size=(5, 3))
    ts = np.arange(5) * 0.1
    write_tum_trajectory(tmp_path / "t.txt", ts, T)
    ts2, T2 = read_tum_trajectory(tmp_path / "t.txt")
    assert np.allclose(ts, ts2) and np.allclose(T, T2, atol=1e-7)
    (tmp_path / "bad.txt").write_text("0 1 2 3\n")
    with pytest.raises(DataError, match=r"bad.txt:1: expected 8 values"):
        read_tum_trajectory(tmp_path / "bad.txt")


def test_cli_bad_input_is_one_line_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "evennicer", "info", "--set", "tracking.iters=x"],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "tracking.iters" in r.stderr
    assert "Traceback" not in r.stderr


def test_depth_beyond_the_sensor_range_is_invalid(tum_slice):
    from evennicer.config import load_config
    from evennicer.data import open_dataset

    cfg = load_config("tum/fr1_rpy", [f"data.path={tum_slice}", "data.num_frames=2"])
    full = open_dataset(cfg.camera, cfg.data)[1].depth
    cfg.camera.depth_max = 1.0
    cut = open_dataset(cfg.camera, cfg.data)[1].depth
    assert (full > 1.0).any() and cut.max() <= 1.0
    keep = full <= 1.0
    np.testing.assert_array_equal(cut[keep], full[keep])
    assert (cut[~keep] == 0).all()


def test_tum_associate_hand_computed():
    from evennicer.data.tum import associate

    # each a matched to its nearest b within max_dt; 0.2 has no partner (0.5 is too far)
    assert associate(np.array([0.0, 0.1, 0.2]), np.array([0.005, 0.095, 0.5]), 0.02) == {0: 0, 1: 1}
    # one-to-one, smallest difference first: 0.01 (|d| = 0.002) wins b = 0.008 over 0.0 (0.008)
    assert associate(np.array([0.0, 0.01]), np.array([0.008]), 0.02) == {1: 0}
    # then the loser takes the next free partner
    assert associate(np.array([0.0, 0.01]), np.array([0.008, -0.005]), 0.02) == {1: 0, 0: 1}
    # strictly below max_dt; empty inputs
    assert associate(np.array([0.0]), np.array([0.5]), 0.5) == {}
    assert associate(np.array([]), np.array([1.0]), 0.1) == {}
    assert associate(np.array([1.0]), np.array([]), 0.1) == {}
