import json

import numpy as np
import pytest
import torch

import slam_toy
from evennicer.cli.main import main as cli_main
from evennicer.config import load_config
from evennicer.errors import RunError
from evennicer.geometry import const_speed_guess
from evennicer.runs import RunDir
from evennicer.slam.checkpoint import load_scene_model
from evennicer.slam.recorder import RunRecorder
from evennicer.slam.system import SLAM, frame_schedule, is_mapping_frame, run_slam

CPU = torch.device("cpu")
TINY = ["rendering.n_samples=8", "rendering.n_surface=4", "decoders.fourier_scale=3",
        "tracking.iters=2", "tracking.pixels=48", "tracking.ignore_edge_w=4", "tracking.ignore_edge_h=4",
        "mapping.iters=2", "mapping.iters_first=3", "mapping.pixels=64", "mapping.every_frame=2",
        "mapping.keyframe_every=2", "mapping.refine_iters=2", "mapping.refine_outer=1",
        "tracking.lost_depth_residual=100", "output.mesh_resolution=0.12"]


def tiny(*extra):
    return load_config(None, TINY + list(extra))


def test_schedule_and_mapping_frames():
    cfg = tiny("events.rgbd_every=3", "mapping.every_frame=3")
    assert frame_schedule(8, cfg) == list(range(8))
    assert [t for t in range(8) if is_mapping_frame(t, cfg, t == 0)] == [0, 3, 6]
    sub = tiny("events.rgbd_every=3", "events.baseline=subsample", "mapping.every_frame=5")
    assert frame_schedule(8, sub) == [0, 3, 6]
    assert all(is_mapping_frame(t, sub, t == 0) for t in [0, 3, 6])
    plain = tiny("mapping.every_frame=5")
    assert [t for t in range(12) if is_mapping_frame(t, plain, t == 0)] == [0, 5, 10]
    odd = tiny("events.rgbd_every=3", "mapping.every_frame=5")  # not a multiple: every RGB-D frame
    assert [t for t in range(10) if is_mapping_frame(t, odd, t == 0)] == [0, 3, 6, 9]


def test_strict_sparse_rgbd_mapper_never_reads_hidden_frames():
    cfg = tiny("events.rgbd_every=3", "mapping.every_frame=3")
    ds = slam_toy.ToyDataset(8)  # the last frame (7) is event-only: refinement must not use it
    slam = SLAM(cfg, ds, CPU, strict_rgbd=True)
    reads = []
    orig = slam.ds.rgbd
    slam.ds.rgbd = lambda i: (reads.append(i), orig(i))[1]
    mapped = []
    orig_map = slam.mapper.map_frame
    slam.mapper.map_frame = lambda model, rgb, depth, c2w, kfs, first=False: (
        mapped.append(rgb.copy()), orig_map(model, rgb, depth, c2w, kfs, first))[1]
    summary = slam.run()
    assert summary["status"] == "completed"
    assert reads and all(i % 3 == 0 for i in reads)
    assert len(mapped) == 3
    for rgb, t in zip(mapped, [0, 3, 6]):
        np.testing.assert_array_equal(rgb, ds[t].rgb)
    with pytest.raises(AssertionError):
        slam.ds.rgbd(1)  # the wrapper really is strict
    tr = slam.trajectory()
    assert tr["rgbd"].tolist() == [t % 3 == 0 for t in range(8)]
    # NICE-SLAM at tau, 'extrapolate': event-only frames are the constant-speed extrapolation
    est = tr["est"]
    np.testing.assert_allclose(est[2], const_speed_guess(est[1], est[0]), atol=1e-9)
    np.testing.assert_allclose(est[7], const_speed_guess(est[6], est[5]), atol=1e-9)


def test_subsample_baseline_processes_every_tau_th_frame(tmp_path):
    cfg = tiny("events.rgbd_every=3", "events.baseline=subsample", "output.mesh=false")
    ds = slam_toy.ToyDataset(7)
    summary = run_slam(cfg, ds, CPU, RunDir.create(tmp_path / "run"), strict_rgbd=True)
    assert summary["status"] == "completed" and summary["frames_total"] == 3
    tr = np.load(tmp_path / "run" / "traj.npz")
    assert tr["frame_ids"].tolist() == [0, 3, 6]
    assert summary["mapping_calls"] == 3


def test_lost_tracking_stops_cleanly_and_writes_every_output(tmp_path):
    cfg = tiny("tracking.lost_max_jump=0.0")  # any motion counts as a jump
    ds = slam_toy.ToyDataset(6)
    out = tmp_path / "run"
    summary = run_slam(cfg, ds, CPU, RunDir.create(out))
    assert summary["status"] == "lost"
    assert summary["failed_at"] == 1 and summary["frames_processed"] == 1
    for name in ("config.yaml", "log.txt", "traj_est.txt", "traj_gt.txt", "traj.npz",
                 "summary.json", "mesh.ply"):
        assert (out / name).is_file(), name
    assert list((out / "ckpt").glob("ckpt_*.pt"))
    assert "lost tracking at frame 1" in (out / "log.txt").read_text()
    assert json.loads((out / "summary.json").read_text())["status"] == "lost"


def test_resume_gives_the_same_trajectory(tmp_path):
    cfg = tiny("output.ckpt_every=2", "output.mesh=false")
    full = run_slam(cfg, slam_toy.ToyDataset(5), CPU, RunDir.create(tmp_path / "a"))
    assert full["status"] == "completed"
    # stop after 3 frames (the last checkpoint is after 2), then resume to the end
    part = run_slam(cfg, slam_toy.ToyDataset(5), CPU, RunDir.create(tmp_path / "b"), stop_after=3)
    assert part["status"] == "stopped"
    rest = run_slam(cfg, slam_toy.ToyDataset(5), CPU, RunDir.create(tmp_path / "b", resume=True),
                    resume=True)
    assert rest["status"] == "completed" and rest["frames_processed"] == 5
    a = np.load(tmp_path / "a" / "traj.npz")
    b = np.load(tmp_path / "b" / "traj.npz")
    assert a["frame_ids"].tolist() == b["frame_ids"].tolist()
    np.testing.assert_allclose(b["est"], a["est"], atol=1e-5, rtol=0)
    assert not np.allclose(a["est"][1:], a["gt"][1:], atol=1e-7)  # it really tracked


def test_resume_refuses_a_checkpoint_of_another_version(tmp_path):
    cfg = tiny("output.ckpt_every=2", "output.mesh=false")
    out = tmp_path / "run"
    run_slam(cfg, slam_toy.ToyDataset(4), CPU, RunDir.create(out), stop_after=3)
    (path,) = sorted((out / "ckpt").glob("ckpt_*.pt"))
    ck = torch.load(path, weights_only=False)
    ck["run"]["extra_field"] = 1        # a field this version's RunState does not have
    del ck["keyframes"][0]["index"]     # a field its Keyframe needs
    torch.save(ck, path)
    with pytest.raises(RunError, match=r"another version \(run: unknown extra_field, keyframe: no index\)"):
        run_slam(cfg, slam_toy.ToyDataset(4), CPU, RunDir.create(out, resume=True), resume=True)


def test_load_scene_model_is_the_model_the_run_ended_with(tmp_path):
    cfg = tiny("output.mesh=false")
    rd = RunDir.create(tmp_path / "run")
    slam = SLAM(cfg, slam_toy.ToyDataset(3), CPU, RunRecorder(rd))
    slam.recorder.start(cfg, "nice", len(slam.schedule), "cpu", slam.bound, slam.grows, None)
    slam.run()
    model = load_scene_model(rd.root)
    want = slam.model.state_dict()
    got = model.state_dict()
    assert set(got) == set(want) and all(torch.equal(got[k], want[k]) for k in want)
    pts = torch.rand(100, 3, generator=torch.Generator().manual_seed(0)) * (slam.model.bound[:, 1]
                                                                            - slam.model.bound[:, 0])
    pts = pts + slam.model.bound[:, 0]
    with torch.no_grad():
        for a, b in zip(model.query(pts, "color"), slam.model.query(pts, "color")):
            assert torch.equal(a, b)
    with pytest.raises(RunError, match="does not match the config"):
        load_scene_model(rd.root, cfg=tiny("grid.c_dim=8"))
    with pytest.raises(RunError, match="no config.yaml"):
        load_scene_model(tmp_path)


def test_cli_run_on_the_tum_slice(tum_slice, tmp_path):
    out = tmp_path / "tum"
    args = ["run", "tum/fr1_rpy", "--out", str(out), "--quiet", "--set", f"data.path={tum_slice}"]
    for s in TINY + ["mapping.every_frame=4", "data.num_frames=5"]:
        args += ["--set", s]
    rc = cli_main(args)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_total"] == 5 and summary["method"] == "nice" and summary["tau"] == 1
    assert summary["status"] in ("completed", "lost")
    assert rc == (0 if summary["status"] == "completed" else 1)  # run's exit codes
    for name in ("config.yaml", "log.txt", "traj_est.txt", "traj_gt.txt", "traj.npz", "mesh.ply"):
        assert (out / name).is_file(), name
    lines = [ln for ln in (out / "traj_est.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(lines) == summary["frames_processed"] and len(lines[0].split()) == 8
    # an existing run directory needs --force or --resume (one-line error, exit 2)
    assert cli_main(["run", "tum/fr1_rpy", "--out", str(out), "--quiet"]) == 2


def test_loss_jump_warning():
    from evennicer.slam.system import loss_jump_warning

    rows = [{"rgbd": 1, "rgbd_loss": v} for v in (100.0, 120.0, 90.0, 110.0, 105.0)]
    rows.append({"rgbd": 0, "rgbd_loss": float("nan")})  # event-only frames do not count
    assert loss_jump_warning(rows, 2000.0) is None
    msg = loss_jump_warning(rows, 3.08e7)
    assert msg is not None and "the median of the 5 earlier RGB-D frames" in msg
    assert loss_jump_warning(rows[:3], 3.08e7) is None  # too few frames to judge
    assert loss_jump_warning(rows, float("nan")) is None
