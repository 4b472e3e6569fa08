"""Bad input, one case per class (issue 22): each gives its exit code (2 bad input, 1 a run that
did not succeed), one line on stderr naming the file or key, no traceback, and leaves nothing
that blocks the corrected rerun into the same --out. Fixtures are made on the fly (a 64x48
synthetic scene of 6 frames); the CLI runs in this process (``evennicer.cli.main.main``)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from evennicer.cli.main import main

FAST = ["--quiet", "--set", "output.mesh=false", "--set", "mapping.color_refine=false",
        "--set", "tracking.iters=2", "--set", "mapping.iters_first=4", "--set", "mapping.iters=2"]


def cli(capsys, *args: str) -> tuple[int, str, str]:
    try:
        rc = main([str(a) for a in args])
    except SystemExit as e:  # argparse
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def one_line_error(rc: int, err: str, *needles: str, code: int = 2) -> None:
    assert rc == code, err
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    from evennicer.data.synth import generate

    out = tmp_path_factory.mktemp("scene") / "room0"
    generate("room0", out, frames=6, width=64, height=48, speed=2.0, progress=False, supersample=1)
    return out


def copied(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


@pytest.fixture
def copy(scene, tmp_path) -> Path:
    return copied(scene, tmp_path / "scene")


def run_args(data: Path, out: Path, *extra: str) -> list[str]:
    return ["run", "synthetic/tiny", "--out", out, "--set", f"data.path={data}", *FAST, *extra]


def assert_nothing_left(out: Path) -> None:
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())


# ------------------------------------------------------------------ config values and options
@pytest.mark.parametrize("kv,key", [("tracking.lr=.nan", "tracking.lr"),
                                    ("events.scale=.nan", "events.scale"),
                                    ("tracking.w_color=.inf", "tracking.w_color"),
                                    ("tracking.lr=0", "tracking.lr"),
                                    ("mapping.lr_color=-1", "mapping.lr_color"),
                                    ("simulator.log_eps=0", "simulator.log_eps")])
def test_non_finite_or_non_positive_config_values(capsys, scene, tmp_path, kv, key):
    out = tmp_path / "run"
    rc, _, err = cli(capsys, *run_args(scene, out, "--set", kv))
    one_line_error(rc, err, key)
    assert_nothing_left(out)


@pytest.mark.parametrize("args,needle", [
    (["train-eventnet", "--data", "x", "--out", "w.pt", "--lr", "-1"], "--lr"),
    (["train-eventnet", "--data", "x", "--out", "w.pt", "--scale", "nan"], "--scale"),
    (["pretrain-decoders", "--lr-grid", "-1"], "--lr-grid"),
    (["pretrain-decoders", "--held-out", "room0"], "room0:2000"),
    (["bench", "smoke", "--timeout", "-5"], "--timeout"),
    (["synth", "room0", "--out", "s", "--speed", "inf"], "--speed"),
])
def test_bad_cli_numbers(capsys, tmp_path, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    rc, _, err = cli(capsys, *args)
    one_line_error(rc, err, needle)
    assert not any(tmp_path.iterdir())


def test_run_help_documents_the_exit_codes(capsys):
    rc, out, _ = cli(capsys, "run", "--help")
    assert rc == 0 and "exit codes: 0 completed; 1 tracking lost or failed" in " ".join(out.split())


# ------------------------------------------------------------------ output paths
def test_out_is_a_file_or_lies_under_one(capsys, scene, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    rc, _, err = cli(capsys, *run_args(scene, f))
    one_line_error(rc, err, str(f), "is a file")
    rc, _, err = cli(capsys, *run_args(scene, f / "run"))
    one_line_error(rc, err, str(f / "run"), "is a file")
    assert f.read_text() == "x"


def test_out_name_too_long(capsys, scene, tmp_path):
    out = tmp_path / ("n" * 300)
    rc, _, err = cli(capsys, *run_args(scene, out))
    one_line_error(rc, err, "longer than a file name may be")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_out_in_a_read_only_place(capsys, scene, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        rc, _, err = cli(capsys, *run_args(scene, ro / "run"))
        one_line_error(rc, err, "not writable")
    finally:
        ro.chmod(0o700)


def test_files_of_the_wrong_kind_in_the_run_directory(capsys, scene, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "ckpt").write_text("x")
    rc, _, err = cli(capsys, *run_args(scene, out, "--force"))
    one_line_error(rc, err, str(out / "ckpt"), "is a file")
    (out / "ckpt").unlink()
    (out / "log.txt").mkdir()
    rc, _, err = cli(capsys, *run_args(scene, out, "--force"))
    one_line_error(rc, err, str(out / "log.txt"), "is a folder")
    assert (out / "log.txt").is_dir()  # nothing of the user's was removed


@pytest.mark.parametrize("cmd", ["events", "bench", "train-eventnet", "pretrain-decoders"])
def test_other_commands_refuse_an_output_under_a_file(capsys, scene, tmp_path, cmd):
    f = tmp_path / "file"
    f.write_text("x")
    out = f / "sub"
    args = {"events": ["events", scene, "--out", out, "--quiet"],
            "bench": ["bench", "smoke", "--out", out, "--quiet"],
            "train-eventnet": ["train-eventnet", "--data", scene, "--out", out, "--steps", "1",
                               "--quiet"],
            "pretrain-decoders": ["pretrain-decoders", "--out", out, "--quiet"]}[cmd]
    rc, _, err = cli(capsys, *args)
    one_line_error(rc, err, str(out), "is a file")


def test_a_failed_start_leaves_nothing_and_the_rerun_just_works(capsys, scene, tmp_path):
    out = tmp_path / "run"
    rc, _, err = cli(capsys, *run_args(scene, out, "--set", "data.start=99"))
    one_line_error(rc, err, "data.start=99", "past the last frame")
    assert not out.exists()
    rc, _, err = cli(capsys, *run_args(scene, out, "--set", "data.num_frames=3"))
    assert rc == 0, err
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"


@pytest.mark.parametrize("preset", ["replica/room0", "replica/evennicer_office2"])
def test_replica_preset_without_nice_slams_weights(capsys, tmp_path, monkeypatch, preset):
    """The Replica presets load NICE-SLAM's pretrained/middle_fine.pt (decoders.geometry: nice):
    without it, one line before any data is read, naming the file, where NICE-SLAM publishes it
    and our bundled decoders as the alternative."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run"
    rc, _, err = cli(capsys, "run", preset, "--out", out)
    one_line_error(rc, err, "pretrained/middle_fine.pt", "github.com/cvg/nice-slam",
                   "--set decoders.geometry=pretrained")
    assert_nothing_left(out)
    (tmp_path / "pretrained").mkdir()
    (tmp_path / "pretrained" / "middle_fine.pt").write_bytes(b"")
    rc, _, err = cli(capsys, "run", preset, "--out", out)  # with the file: on to the dataset
    one_line_error(rc, err, "Datasets/Replica/")
    assert_nothing_left(out)


# ------------------------------------------------------------------ the dataset
def test_eight_bit_depth_png(capsys, copy, tmp_path):
    import cv2

    p = copy / "results" / "depth000003.png"
    d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(p), (d // 256).astype(np.uint8))
    rc, _, err = cli(capsys, *run_args(copy, tmp_path / "run"))
    one_line_error(rc, err, "depth000003.png", "8-bit")
    assert_nothing_left(tmp_path / "run")


def test_truncated_jpeg(capsys, copy, tmp_path):
    p = copy / "results" / "frame000005.jpg"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    rc, _, err = cli(capsys, *run_args(copy, tmp_path / "run"))
    one_line_error(rc, err, "frame000005.jpg", "truncated")


def test_truncated_jpeg_outside_the_decoded_sample(capsys, copy, tmp_path, monkeypatch):
    """Every frame's file is checked for its end marker, not only the fully decoded sample
    (here 2 frames, so that the tiny scene has frames outside it)."""
    from evennicer.data import validate
    from evennicer.data.validate import sample_indices

    monkeypatch.setattr(validate, "SAMPLE", 2)
    n = len(list((copy / "results").glob("frame*.jpg")))
    i = next(k for k in range(n) if k not in sample_indices(n))
    p = copy / "results" / f"frame{i:06d}.jpg"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) * 3 // 4])
    rc, _, err = cli(capsys, *run_args(copy, tmp_path / "run"))
    one_line_error(rc, err, p.name, "truncated")
    assert_nothing_left(tmp_path / "run")


def test_missing_frame_is_found_before_any_work(capsys, copy, tmp_path):
    (copy / "results" / "depth000004.png").unlink()
    rc, _, err = cli(capsys, *run_args(copy, tmp_path / "run"))
    one_line_error(rc, err, "depth000004.png", "missing")
    assert_nothing_left(tmp_path / "run")


def test_depth_out_of_range_for_the_scale(capsys, copy, tmp_path):
    cam = copy / "camera.yaml"
    cam.write_text(cam.read_text().replace("png_depth_scale:", "png_depth_scale: 1.0 #"))
    rc, _, err = cli(capsys, *run_args(copy, tmp_path / "run"))
    one_line_error(rc, err, "camera.png_depth_scale=1", "median depth")


def test_non_rigid_pose_is_refused_and_a_nearly_rigid_one_fixed(capsys, copy, tmp_path):
    traj = copy / "traj.txt"
    rows = np.loadtxt(traj).reshape(-1, 4, 4)
    bad = rows.copy()
    bad[2, :3, :3] *= 1.3  # a scaled rotation: not rigid
    np.savetxt(traj, bad.reshape(-1, 16), fmt="%.9f")
    rc, _, err = cli(capsys, *run_args(copy, tmp_path / "run"))
    one_line_error(rc, err, f"{traj}:3", "not rigid")
    near = rows.copy()
    near[1:, :3, :3] += 2e-4  # orthonormal to ~1e-4 only, as a real recording's pose file
    np.savetxt(traj, near.reshape(-1, 16), fmt="%.9f")
    from evennicer.config import load_config
    from evennicer.data import open_dataset

    cfg = load_config("synthetic/tiny", [f"data.path={copy}"])
    ds = open_dataset(cfg.camera, cfg.data)
    R = ds.poses[:, :3, :3]
    assert np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max() < 1e-9
    assert any("5 of 6 rotations re-orthonormalised" in n for n in ds.notes)


def test_a_bad_frame_found_mid_sequence_writes_summary_and_log(capsys, copy, tmp_path, monkeypatch):
    import evennicer.data.validate as validate

    monkeypatch.setattr(validate, "SAMPLE", 2)  # frames 0 and 5 decoded; frame 3's body is not
    p = copy / "results" / "depth000003.png"
    data = p.read_bytes()
    p.write_bytes(data[:60] + data[-12:])  # header and IEND end marker read, the image does not
    out = tmp_path / "run"
    rc, _, err = cli(capsys, *run_args(copy, out))
    one_line_error(rc, err, "depth000003.png")
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "depth000003.png" in s["fail_reason"]
    assert s["frames_processed"] == 3
    last = (out / "log.txt").read_text().strip().splitlines()[-1]
    assert "end: failed" in last or "failed" in last


# ------------------------------------------------------------------ events
def _events_npz(path: Path, t: np.ndarray) -> Path:
    n = len(t)
    rng = np.random.default_rng(0)
    np.savez(path, x=rng.integers(0, 64, n), y=rng.integers(0, 48, n), t=np.sort(t),
             p=rng.integers(0, 2, n))
    return path


def test_events_must_cover_the_frames_and_be_enough(capsys, scene, tmp_path):
    out = tmp_path / "run"
    base = run_args(scene, out, "--set", "events.enabled=true")
    rc, _, err = cli(capsys, *base)
    one_line_error(rc, err, "event_images.h5", "evennicer events")
    late = _events_npz(tmp_path / "late.npz", 1000.0 + np.linspace(0, 0.2, 5000))
    rc, _, err = cli(capsys, *base, "--set", f"data.events_path={late}")
    one_line_error(rc, err, "late.npz", "covered")
    few = _events_npz(tmp_path / "few.npz", np.array([0.0, 0.01, 0.05, 0.1, 0.17]))
    rc, _, err = cli(capsys, *base, "--set", f"data.events_path={few}")
    one_line_error(rc, err, "few.npz", "too few")
    assert_nothing_left(out)


# ------------------------------------------------------------------ silent wrong results
@pytest.mark.parametrize("lr", ["1e-12", "1000"])
def test_a_tracker_that_never_moves_or_diverges_exits_1(capsys, scene, tmp_path, lr):
    out = tmp_path / "run"
    # lost-tracking limits out of reach: the run goes to its end, where it is judged
    rc, _, err = cli(capsys, *run_args(scene, out, "--set", f"tracking.lr={lr}",
                                       "--set", "tracking.lost_depth_residual=100",
                                       "--set", "tracking.lost_max_jump=100"))
    assert rc == 1, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] in ("failed", "lost") and s["fail_reason"]
    if lr == "1e-12":  # steps too small to move the pose
        assert s["status"] == "failed" and "never moved" in s["fail_reason"]
        assert "failed: the tracker never moved" in (out / "log.txt").read_text()


# ------------------------------------------------------------------ resume
KEEP_GOING = ["--set", "output.ckpt_every=2", "--set", "tracking.lost_depth_residual=100",
              "--set", "tracking.lost_max_jump=100"]  # a tiny map: never lost


@pytest.fixture(scope="module")
def finished(scene, tmp_path_factory):
    """A finished 6-frame run with checkpoints after 4 and 6 frames."""
    out = tmp_path_factory.mktemp("runs") / "run"
    rc = main([str(a) for a in run_args(scene, out, *KEEP_GOING)])
    assert rc == 0
    return out


@pytest.fixture
def run_copy(finished, tmp_path) -> Path:
    return copied(finished, tmp_path / "run")


def resume_args(scene: Path, out: Path, *extra: str) -> list[str]:
    return [*run_args(scene, out, *KEEP_GOING, *extra), "--resume"]


def test_resume_refuses_a_changed_config(capsys, scene, run_copy):
    rc, _, err = cli(capsys, *resume_args(scene, run_copy, "--set", "tracking.pixels=50",
                                          "--set", "grid.c_dim=8"))
    one_line_error(rc, err, "changed config", "grid.c_dim", "tracking.pixels")
    # allowed keys may change (output, eval)
    rc, _, err = cli(capsys, *resume_args(scene, run_copy, "--set", "eval.psnr_frames=1"))
    assert rc == 0, err


def test_resume_refuses_another_dataset(capsys, scene, run_copy, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(scene, other)
    rc, _, err = cli(capsys, *resume_args(other, run_copy))
    one_line_error(rc, err, "changed config", "data.path")
    # the same path with other content (here: the poses)
    traj = scene / "traj.txt"
    saved = traj.read_text()
    try:
        rows = np.loadtxt(traj)
        rows[-1, 3] += 0.01
        np.savetxt(traj, rows, fmt="%.9f")
        rc, _, err = cli(capsys, *resume_args(scene, run_copy))
        one_line_error(rc, err, "another dataset", "poses")
    finally:
        traj.write_text(saved)


def test_resume_falls_back_past_a_corrupt_checkpoint_and_cleans_temporaries(capsys, scene, run_copy):
    ck = run_copy / "ckpt"
    newest = sorted(ck.glob("ckpt_*.pt"))[-1]
    newest.write_bytes(b"not a checkpoint")
    tmp = ck / ".ckpt_000008.pt.abcdefgh.pt"
    tmp.write_bytes(b"half")
    rc, _, err = cli(capsys, *resume_args(scene, run_copy))
    assert rc == 0, err
    assert not tmp.exists()
    log = (run_copy / "log.txt").read_text()
    assert "skipped an unreadable checkpoint" in log and "from ckpt_000004.pt" in log


def test_resume_from_a_checkpoint_of_wrong_content(capsys, scene, run_copy):
    import torch

    for p in (run_copy / "ckpt").glob("ckpt_*.pt"):
        torch.save({"hello": 1}, p)
    rc, _, err = cli(capsys, *resume_args(scene, run_copy))
    one_line_error(rc, err, "not a run checkpoint", "model")


# ------------------------------------------------------------------ bench
def test_bench_dry_run_fails_for_a_suite_whose_jobs_all_fail(capsys, tmp_path):
    suite = tmp_path / "bad.yaml"
    suite.write_text("name: bad\nscenes:\n  - {name: room0, synth: {preset: room0, frames: 6, "
                     "width: 64, height: 48, seed: 0}}\nmethods:\n  - {name: nice, config: synthetic/tiny}\n"
                     "tau: [1]\nseeds: [0]\nset: [tracking.lr=-1]\n")
    rc, _, err = cli(capsys, "bench", suite, "--out", tmp_path / "b", "--dry-run", "--quiet")
    one_line_error(rc, err, "tracking.lr", "1 of 1 jobs")
    assert not (tmp_path / "b").exists()


def test_corrupt_train_eventnet_checkpoint(capsys, scene, tmp_path):
    w = tmp_path / "w.pt"
    (tmp_path / "w.pt.ckpt").write_bytes(b"\x80\x04garbage")
    rc, _, err = cli(capsys, "train-eventnet", "--data", scene, "--out", w, "--steps", "1", "--base",
                     "4", "--batch", "2", "--scale", "0.5", "--resume", "--quiet")
    one_line_error(rc, err, "w.pt.ckpt", "corrupt")
    assert not w.exists()


def test_progress_bar_shows_no_nan_loss(capsys, scene, tmp_path):
    out = tmp_path / "run"
    args = [a for a in run_args(scene, out, "--set", "data.num_frames=3") if a != "--quiet"]
    rc, _, err = cli(capsys, *args)
    assert rc == 0, err
    assert "loss=" in err and "loss=nan" not in err and "loss=-" not in err


KILLER = """
import os, sys
import evennicer.slam.checkpoint as ck
from evennicer.cli.main import main
real, calls = ck.torch.save, []
def save(state, path):  # the second checkpoint: half written, then the process dies (kill -9)
    calls.append(path)
    if len(calls) == 2:
        real(state, path)
        with open(path, "r+b") as fh:
            fh.truncate(os.path.getsize(path) // 2)
        os._exit(137)
    real(state, path)
ck.torch.save = save
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_killed_during_a_checkpoint_write_resumes_to_the_same_trajectory(capsys, scene, finished,
                                                                         tmp_path):
    import subprocess
    import sys

    out = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-c", KILLER, *map(str, run_args(scene, out, *KEEP_GOING))],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 137, r.stderr[-2000:]
    ck = out / "ckpt"
    assert [p.name for p in ck.glob("ckpt_*.pt")] == ["ckpt_000002.pt"]
    assert list(ck.glob(".ckpt_*"))  # the half-written temporary a kill leaves
    rc, _, err = cli(capsys, *resume_args(scene, out))
    assert rc == 0, err
    assert not list(ck.glob(".ckpt_*"))
    a, b = np.load(finished / "traj.npz"), np.load(out / "traj.npz")
    assert a["frame_ids"].tolist() == b["frame_ids"].tolist()
    np.testing.assert_allclose(b["est"], a["est"], atol=1e-5, rtol=0)
