"""Evaluation: ATE (evo vs an independent Umeyama), mesh metrics, depth L1, PSNR/SSIM, run dirs, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from evennicer.cli.main import main as cli_main
from evennicer.config import EvalConfig
from evennicer.data.io import write_depth_png, write_replica_traj
from evennicer.eval import ate, ate_summary, evaluate_run, mesh_metrics, point_metrics
from evennicer.geometry import PinholeCamera

trimesh = pytest.importorskip("trimesh")


# ---------------------------------------------------------------- helpers (also used by test_bench)

def random_traj(n: int = 25, seed: int = 0) -> np.ndarray:
    """(n, 4, 4) smooth-ish random c2w poses."""
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    rv = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), 0)
    T[:, :3, :3] = Rotation.from_rotvec(rv).as_matrix()
    T[:, :3, 3] = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), 0)
    return T


def umeyama_se3(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Independent closed form (Umeyama 1991, no scale): R, t minimising sum |R src + t - dst|^2."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    U, _, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    return R, mu_d - R @ mu_s


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    from evennicer.eval.depth import look_at as la

    return la(np.asarray(eye, float), np.asarray(target, float), np.asarray(up, float))


def room_mesh(size=(4.0, 3.0, 2.6)):
    """A closed box room centred at (0, 0, 1.3), z up."""
    m = trimesh.creation.box(extents=size)
    m.apply_translation([0, 0, size[2] / 2])
    return m


def make_box_dataset(root: Path, n: int = 12, h: int = 48, w: int = 64) -> Path:
    """A synthetic-layout dataset (Replica files + meta.json, camera.yaml, mesh.ply) of a box room,
    rendered with the Open3D ray caster; colour is a smooth function of the hit point in [0.2, 0.8]."""
    from evennicer.eval.depth import MeshCaster

    root.mkdir(parents=True, exist_ok=True)
    (root / "results").mkdir(exist_ok=True)
    mesh = room_mesh()
    mesh.export(root / "mesh.ply")
    cam = PinholeCamera(h, w, w * 0.5, w * 0.5, (w - 1) / 2, (h - 1) / 2)
    caster = MeshCaster(mesh.vertices, mesh.faces)
    poses = []
    for i in range(n):
        a = 0.6 * i / max(n - 1, 1)
        eye = np.array([0.3 * np.cos(a), 0.3 * np.sin(a), 1.3])
        poses.append(look_at(eye, eye + [np.cos(a + 0.3), np.sin(a + 0.3), -0.1]))
    poses = np.stack(poses)
    v, u = np.mgrid[0:h, 0:w]
    for i, c2w in enumerate(poses):
        depth, _ = caster.render(c2w, cam)
        pc = np.stack([(u - cam.cx) / cam.fx * depth, (v - cam.cy) / cam.fy * depth, depth], -1)
        p = pc @ c2w[:3, :3].T + c2w[:3, 3]
        rgb = 0.5 + 0.3 * np.stack([np.sin(3 * p[..., 0]), np.sin(4 * p[..., 1] + 1),
                                    np.sin(5 * p[..., 2])], -1)
        cv2.imwrite(str(root / "results" / f"frame{i:06d}.png"),
                    cv2.cvtColor((rgb * 255).round().astype(np.uint8), cv2.COLOR_RGB2BGR))
        write_depth_png(root / "results" / f"depth{i:06d}.png", depth, 6553.5)
    write_replica_traj(root / "traj.txt", poses)
    (root / "meta.json").write_text(json.dumps({"preset": "box", "fps": 30.0, "n_frames": n,
                                                "timestamps": (np.arange(n) / 30.0).tolist(),
                                                "bound": [[-2, 2], [-1.5, 1.5], [0, 2.6]]}))
    (root / "camera.yaml").write_text(yaml.safe_dump({"camera": {
        "height": h, "width": w, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
        "png_depth_scale": 6553.5}}))
    return root


def make_run_dir(run: Path, dataset: Path, *, offset=(0.0, 0.0, 0.0), noise: float = 0.0,
                 mesh_shift=(0.0, 0.0, 0.0), status: str = "completed", seed: int = 0) -> Path:
    """A run directory as `evennicer run` writes it, by hand: est = GT + offset (+ noise)."""
    from evennicer.data.io import read_replica_traj, write_tum_trajectory

    run.mkdir(parents=True, exist_ok=True)
    gt = read_replica_traj(dataset / "traj.txt")
    n = len(gt) if status == "completed" else len(gt) // 2
    gt = gt[:n]
    est = gt.copy()
    est[:, :3, 3] += np.asarray(offset)
    est[:, :3, 3] += np.random.default_rng(seed).normal(scale=noise, size=(n, 3))
    est[0] = gt[0]
    ts = np.arange(n) / 30.0
    np.savez(run / "traj.npz", timestamps=ts, est=est, gt=gt, rgbd=np.ones(n, bool), frame_ids=np.arange(n))
    write_tum_trajectory(run / "traj_est.txt", ts, est)
    write_tum_trajectory(run / "traj_gt.txt", ts, gt)
    (run / "config.yaml").write_text(yaml.safe_dump({"data": {"dataset": "synthetic", "path": str(dataset)}}))
    m = room_mesh()
    m.apply_translation(mesh_shift)
    m.export(run / "mesh.ply")
    total = len(read_replica_traj(dataset / "traj.txt"))
    (run / "summary.json").write_text(json.dumps({
        "status": status, "frames_total": total, "frames_processed": n,
        "failed_at": None if status == "completed" else n, "seconds": 1.0, "seconds_per_frame": 0.1,
        "method": "nice", "tau": 1, "device": "cpu"}))
    return run


SMALL = EvalConfig(mesh_samples=20000, depth_views=4, depth_view_size=24, psnr_frames=3)


# ---------------------------------------------------------------- ATE

def test_ate_rigidly_moved_copy_is_zero_and_unaligned_is_not():
    gt = random_traj()
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_matrix()
    T[:3, 3] = [1.0, -2.0, 0.5]
    est = T @ gt
    assert ate(est, gt)["rmse"] < 1e-9
    assert ate(est, gt, align=False)["rmse"] > 0.1


def test_ate_collinear_trajectory_aligns_first_poses():
    # camera centres on a line: Umeyama's rotation about it is undetermined (evo raises); the
    # first poses are aligned instead, and a rigidly moved copy still gives zero error
    n = 8
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 0, 3] = np.linspace(0.0, 0.7, n)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    T[:3, 3] = [0.5, -0.1, 0.2]
    r = ate(T @ gt, gt)
    assert r["alignment_method"] == "first_pose"
    assert r["rmse"] < 1e-9
    est = gt.copy()
    est[3, 1, 3] += 0.02
    r = ate(est, gt)
    assert r["alignment_method"] == "first_pose" and abs(r["max"] - 0.02) < 1e-9
    assert ate_summary(est, gt)["alignment_method"] == "first_pose"
    assert ate(random_traj(n), random_traj(n, seed=1))["alignment_method"] == "umeyama"


def test_ate_known_offset_unaligned():
    gt = random_traj()
    est = gt.copy()
    d = np.array([0.03, -0.04, 0.0])  # 5 cm
    est[:, :3, 3] += d
    r = ate(est, gt, align=False)
    assert r["rmse"] == pytest.approx(0.05, abs=1e-9)
    assert np.allclose(r["errors"], 0.05)
    assert ate(est, gt)["rmse"] < 1e-9  # a constant offset is removed by the alignment


def test_ate_matches_independent_umeyama():
    gt = random_traj(40, seed=3)
    rng = np.random.default_rng(7)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    T[:3, 3] = [0.5, 0.1, -0.3]
    est = T @ gt
    est[:, :3, 3] += rng.normal(scale=0.02, size=(40, 3))
    r = ate(est, gt)
    R, t = umeyama_se3(est[:, :3, 3], gt[:, :3, 3])
    aligned = est[:, :3, 3] @ R.T + t
    err = np.linalg.norm(aligned - gt[:, :3, 3], axis=1)
    assert r["rmse"] == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-9)
    assert np.allclose(r["errors"], err, atol=1e-9)
    assert np.allclose(r["alignment"][:3, :3], R, atol=1e-9)
    assert r["rmse"] > 0.01


def test_ate_masks_nonfinite_gt_and_checks_shapes():
    from evennicer.errors import DataError

    gt = random_traj(10)
    est = gt.copy()
    gt[4, 0, 3] = np.nan
    assert ate(est, gt)["n"] == 9
    with pytest.raises(DataError):
        ate(est[:5], gt)


def test_rpe_counts_each_step_error_and_ignores_a_global_transform():
    from evennicer.eval.ate import rpe

    n = 12
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 0, 3] = 0.02 * np.arange(n)  # 2 cm per frame along x
    step = Rotation.from_euler("z", 1.0, degrees=True).as_matrix()
    for i in range(1, n):
        gt[i, :3, :3] = gt[i - 1, :3, :3] @ step  # 1 degree per frame
    est = gt.copy()
    est[:, 0, 3] = 0.01 * np.arange(n)  # half the translation of every step
    for i in range(n):
        est[i, :3, :3] = np.eye(3)  # no rotation at all
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    T[:3, 3] = [0.5, 0.1, -0.3]
    r = rpe(T @ est, gt)
    assert r["n"] == n - 1
    assert r["rot_rmse_deg"] == pytest.approx(1.0, abs=1e-6)
    # each step's error E_i = (gt_{i-1}^-1 gt_i)^-1 (est_{i-1}^-1 est_i), computed directly
    err = [np.linalg.inv(np.linalg.inv(gt[i - 1]) @ gt[i]) @ (np.linalg.inv(est[i - 1]) @ est[i])
           for i in range(1, n)]
    e = np.sqrt(np.mean([np.sum(E[:3, 3] ** 2) for E in err]))
    assert r["trans_rmse"] == pytest.approx(e, rel=1e-9)
    assert r["trans_rmse"] > 0.009  # about the missing 1 cm per step
    assert rpe(gt, gt)["trans_rmse"] < 1e-12


# ---------------------------------------------------------------- mesh metrics

def plane(size=2.0, z=0.0):
    v = np.array([[-1, -1, z], [1, -1, z], [1, 1, z], [-1, 1, z]], float) * [size / 2, size / 2, 1]
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)


def test_mesh_against_itself_is_near_zero():
    m = room_mesh((1.0, 1.0, 1.0))
    r = mesh_metrics(m, m, n_samples=200000)
    assert r["accuracy_cm"] < 0.5 and r["completion_cm"] < 0.5
    assert r["completion_ratio_pct"] == pytest.approx(100.0)


@pytest.mark.parametrize("shift", [0.03, 0.08])
def test_mesh_against_shifted_copy_gives_the_shift(shift):
    gt = plane()
    rec = plane(z=shift)
    r = mesh_metrics(rec, gt, n_samples=100000)
    assert r["accuracy_cm"] == pytest.approx(100 * shift, rel=0.03)
    assert r["completion_cm"] == pytest.approx(100 * shift, rel=0.03)
    assert r["completion_ratio_pct"] == pytest.approx(100.0 if shift < 0.05 else 0.0, abs=1.0)


def test_point_metrics_asymmetric():
    gt = np.array([[0, 0, 0], [1, 0, 0]], float)
    rec = np.array([[0, 0, 0.01]])
    m = point_metrics(rec, gt, 0.05)
    assert m["accuracy"] == pytest.approx(0.01)
    assert m["completion"] == pytest.approx((0.01 + np.hypot(1, 0.01)) / 2)
    assert m["completion_ratio"] == pytest.approx(0.5)


def test_icp_recovers_a_small_shift():
    gt = room_mesh((2.0, 1.5, 1.2))
    rec = gt.copy()
    rec.apply_translation([0.02, -0.01, 0.015])
    off = mesh_metrics(rec, gt, n_samples=20000)
    on = mesh_metrics(rec, gt, n_samples=20000, icp=True)
    assert on["icp"] and not off["icp"]
    assert on["accuracy_cm"] < off["accuracy_cm"]
    assert np.allclose(np.asarray(on["icp_transform"])[:3, 3], [-0.02, 0.01, -0.015], atol=2e-3)


def test_frustum_cull_keeps_what_the_camera_sees():
    from evennicer.eval.mesh import cull_mesh

    cam = PinholeCamera(48, 64, 32, 32, 31.5, 23.5)
    c2w = look_at([0, 0, 1.3], [1, 0, 1.3])  # looks along +x only
    culled, fine, seen = cull_mesh(room_mesh(), c2w[None], cam, max_edge=0.2)
    c = culled.triangles_center
    assert len(culled.faces) < len(fine.faces)
    assert np.all(c[:, 0] > -0.3)  # nothing behind the camera
    assert np.any(np.isclose(c[:, 0], 2.0, atol=0.15))  # the wall it faces


def test_occlusion_cull_drops_the_wall_behind_a_box():
    pytest.importorskip("open3d")
    from evennicer.eval.mesh import cull_mesh

    cam = PinholeCamera(48, 64, 32, 32, 31.5, 23.5)
    c2w = look_at([0, 0, 1.3], [1, 0, 1.3])  # looks along +x at the wall x = 2
    box = trimesh.creation.box(extents=(0.2, 1.0, 1.0))
    box.apply_translation([1.0, 0.0, 1.3])  # its shadow on the wall: |y|, |z - 1.3| < 0.5 * 2 / 0.9
    scene = trimesh.util.concatenate([room_mesh(), box])
    frus, _, _ = cull_mesh(scene, c2w[None], cam, max_edge=0.1)
    occ, _, _ = cull_mesh(scene, c2w[None], cam, max_edge=0.1, occlusion_tol=0.02)

    def hidden_wall(m):  # faces of the far wall well inside the box's shadow
        c = m.triangles_center
        return (np.isclose(c[:, 0], 2.0, atol=0.01) & (np.abs(c[:, 1]) < 0.9)
                & (np.abs(c[:, 2] - 1.3) < 0.9))

    def visible_wall(m):  # far wall outside the shadow, still in the frustum
        c = m.triangles_center
        return np.isclose(c[:, 0], 2.0, atol=0.01) & (np.abs(c[:, 1]) > 1.25)

    assert hidden_wall(frus).sum() > 10 and hidden_wall(occ).sum() == 0
    assert visible_wall(occ).sum() > 0 and visible_wall(occ).sum() == visible_wall(frus).sum()
    c = occ.triangles_center  # the box's front face stays, its back face (x = 1.1) goes
    assert np.any(np.isclose(c[:, 0], 0.9, atol=0.01)) and not np.any(np.isclose(c[:, 0], 1.1, atol=0.01))


# ---------------------------------------------------------------- depth L1

def test_depth_l1_identical_zero_and_known_wall_shift():
    pytest.importorskip("open3d")
    from evennicer.eval.depth import MeshCaster, depth_l1, view_camera

    cam = view_camera(32)
    c2w = look_at([0, 0, 0], [0, 0, 5], up=(0, -1, 0))  # identity-like, looks along +z
    big = plane(size=100.0, z=3.0)
    near = plane(size=100.0, z=2.9)
    g, r = MeshCaster(big.vertices, big.faces), MeshCaster(near.vertices, near.faces)
    assert depth_l1(g, g, [c2w], cam)[0] == 0.0
    d, _ = g.render(c2w, cam)
    assert np.allclose(d, 3.0, atol=1e-5)
    assert depth_l1(g, r, [c2w], cam)[0] == pytest.approx(0.1, abs=1e-5)
    far = plane(size=100.0, z=30.0)
    assert depth_l1(g, MeshCaster(far.vertices, far.faces), [c2w], cam, far=20.0)[0] == pytest.approx(3.0)


def test_view_sampler_rejects_unseen_and_stays_in_box():
    pytest.importorskip("open3d")
    from evennicer.eval.depth import MeshCaster, sample_views, view_camera
    from evennicer.eval.mesh import cull_mesh

    cam = view_camera(16)
    room = room_mesh()
    poses = np.stack([look_at([0, 0, 1.3], [np.cos(a), np.sin(a), 1.3]) for a in np.linspace(0, 6.2, 12)])
    _, fine, seen = cull_mesh(room, poses, cam, max_edge=0.3)
    caster = MeshCaster(fine.vertices, fine.faces)
    rng = np.random.default_rng(0)
    views, draws = sample_views(caster, seen, room.bounds[0], room.bounds[1], np.array([0, 0, 1.0]), 5, cam,
                                rng)
    assert 0 < len(views) <= 5 and draws >= len(views)
    for v in views:
        assert -1.41 <= v[0, 3] <= 1.41 and 1.3 + 0.4 - 0.40 <= v[2, 3] <= 1.3 + 0.4 + 0.40
    none_seen = np.zeros_like(seen)
    v2, d2 = sample_views(caster, none_seen, room.bounds[0], room.bounds[1], np.array([0, 0, 1.0]), 3, cam,
                          rng, max_tries=2)
    assert v2 == [] and d2 == 6


# ---------------------------------------------------------------- images

def test_psnr_ssim_known_values():
    from evennicer.eval import psnr, ssim

    rng = np.random.default_rng(0)
    gt = rng.uniform(0.2, 0.8, size=(24, 32, 3))
    assert psnr(gt + 0.1, gt) == pytest.approx(20.0, abs=1e-6)
    assert ssim(gt, gt) == pytest.approx(1.0)
    assert ssim(gt + rng.normal(scale=0.1, size=gt.shape), gt) < 0.9


# ---------------------------------------------------------------- run directories

@pytest.fixture
def box_dataset(tmp_path) -> Path:
    pytest.importorskip("open3d")
    return make_box_dataset(tmp_path / "box")


def test_evaluate_run_writes_metrics_report_and_plots(tmp_path, box_dataset):
    from evennicer.config import CameraConfig, DataConfig
    from evennicer.data import SyntheticDataset

    run = make_run_dir(tmp_path / "run", box_dataset, offset=(0.03, 0.04, 0.0), mesh_shift=(0.0, 0.0, 0.02))
    ds = SyntheticDataset(CameraConfig(), DataConfig(path=str(box_dataset)))

    def renderer(c2w, camera):  # the GT image plus 0.1: PSNR 20 dB on [0.2, 0.8] images
        i = int(np.argmin([np.abs(p[:3, :3] - c2w[:3, :3]).sum() for p in ds.poses]))  # est R = GT R
        return ds[i].rgb + 0.1

    evaluate_run(run, SMALL, renderer=renderer)
    for f in ("metrics.json", "report.md", "plots/trajectory.png", "plots/ate_over_time.png",
              "plots/render_vs_gt.png"):
        assert (run / f).is_file(), f
    saved = json.loads((run / "metrics.json").read_text())
    assert saved["success"] is True and saved["failed_at"] is None
    # est[0] = GT, the rest offset by 5 cm: unaligned RMSE = 5 cm * sqrt((n-1)/n)
    n = len(ds)
    assert saved["ate_unaligned_rmse_cm"] == pytest.approx(5.0 * np.sqrt((n - 1) / n), rel=1e-6)
    # and only the first step is wrong (by the 5 cm): frame-to-frame RPE = 5 cm / sqrt(n - 1)
    assert saved["rpe"]["trans_rmse_cm"] == pytest.approx(5.0 / np.sqrt(n - 1), rel=1e-6)
    assert saved["mesh"]["accuracy_cm"] < 3.0 and saved["mesh"]["completion_ratio_pct"] > 50
    assert saved["depth_l1"]["views"] >= 1 and saved["depth_l1"]["depth_l1_cm"] > 0
    assert saved["render"]["psnr"] == pytest.approx(20.0, abs=0.2)
    assert "ATE" in (run / "report.md").read_text()


def test_evaluate_lost_run_reports_fn_and_skips_render_without_checkpoint(tmp_path, box_dataset):
    run = make_run_dir(tmp_path / "lost", box_dataset, noise=0.01, status="lost")
    res = evaluate_run(run, EvalConfig(mesh_samples=5000, depth_views=0, psnr_frames=2))
    assert res["success"] is False and res["failed_at"] == len(np.load(run / "traj.npz")["est"])
    assert res["ate_rmse_cm"] > 0
    assert "skipped" in res["render"] and "skipped" in res["depth_l1"]
    assert "F(" in (run / "report.md").read_text()


def test_plot_runs_top_down_draws_runs_with_a_trajectory(tmp_path):
    from evennicer.eval.plots import plot_runs_top_down

    gt = np.tile(np.eye(4), (10, 1, 1))
    gt[:, 0, 3] = np.linspace(0, 1, 10)
    for name, n in (("a", 10), ("b", 4)):
        (tmp_path / name).mkdir()
        np.savez(tmp_path / name / "traj.npz", est=gt[:n], gt=gt[:n])
    png = tmp_path / "top.png"
    assert plot_runs_top_down(png, [("a", tmp_path / "a"), ("b lost", tmp_path / "b"),
                                    ("no run", tmp_path / "missing")]) == png
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plot_runs_top_down(tmp_path / "none.png", [("x", tmp_path / "missing")]) is None
    assert not (tmp_path / "none.png").exists()


def test_eval_cli_ok_and_one_line_errors(tmp_path, box_dataset, capsys):
    run = make_run_dir(tmp_path / "run", box_dataset)
    rc = cli_main(["eval", str(run), "--gt", str(box_dataset), "--no-render", "--quiet",
                   "--set", "eval.mesh_samples=5000", "--set", "eval.depth_views=2",
                   "--set", "eval.depth_view_size=16", "--set", "eval.cull=occlusion"])
    assert rc == 0 and (run / "metrics.json").is_file()
    m = json.loads((run / "metrics.json").read_text())["mesh"]
    assert m["cull"] == "occlusion" and m["completion_ratio_pct"] > 50
    capsys.readouterr()
    (tmp_path / "empty").mkdir()
    assert cli_main(["eval", str(tmp_path / "empty")]) == 2
    assert cli_main(["eval", str(tmp_path / "nope")]) == 2
    assert cli_main(["eval", str(run), "--gt", str(tmp_path / "missing_ds")]) == 2
    (run / "traj.npz").unlink()
    (run / "traj_est.txt").unlink()
    assert cli_main(["eval", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("evennicer eval: error:") for line in err)
    assert "trajectory" in err[-1]
