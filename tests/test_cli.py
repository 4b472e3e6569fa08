"""The CLI as a user drives it: every subcommand's --help, and one happy path each (subprocesses)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from evennicer.cli.main import COMMANDS


def cli(*args: str, cwd=None, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    r = subprocess.run([sys.executable, "-m", "evennicer", *args], capture_output=True, text=True,
                       cwd=cwd, env=env)
    if check:
        assert r.returncode == 0, f"evennicer {args} failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return r


def test_top_level_help_version_and_unknown_command():
    r = cli("--help")
    for name in COMMANDS:
        assert name in r.stdout
    assert cli("--version").stdout.startswith("evennicer ")
    bad = cli("frobnicate", check=False)
    assert bad.returncode == 2 and "unknown command 'frobnicate'" in bad.stderr
    assert "Traceback" not in bad.stderr


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_subcommand_has_help(name):
    r = cli(name, "--help")
    assert f"usage: evennicer {name}" in r.stdout


def test_bad_option_value_is_one_line_exit_2(tmp_path):
    r = cli("synth", "room0", "--out", str(tmp_path / "s"), "--width", "-3", check=False)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    r = cli("run", "synthetic/tiny", "--out", str(tmp_path / "r"), "--set", "tracking.pixels=zero",
            check=False)
    assert r.returncode == 2 and "tracking.pixels" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())


def test_happy_path_of_each_command(tmp_path):
    info = json.loads(cli("info", "--json").stdout)
    assert info["device"] in ("cpu", "cuda")

    scene = tmp_path / "room0"
    cli("synth", "room0", "--out", str(scene), "--frames", "8", "--width", "64", "--height", "48",
        "--speed", "2", "--quiet")
    assert (scene / "mesh.ply").is_file() and (scene / "results" / "frame000007.jpg").is_file()

    cli("events", str(scene), "--quiet")
    assert (scene / "events" / "event_images.h5").is_file()

    run = tmp_path / "run"
    r = cli("run", "synthetic/evennicer", "--out", str(run), "--quiet", "--set", f"data.path={scene}",
        "--set", "events.rgbd_every=3", "--set", "mapping.every_frame=3",
        *[a for kv in ("tracking.iters=2", "tracking.pixels=32", "mapping.iters=2", "mapping.iters_first=5",
                       "mapping.pixels=64", "mapping.refine_iters=2", "mapping.refine_outer=1",
                       "rendering.n_samples=8", "rendering.n_surface=4", "events.scale=0.25",
                       "output.mesh_resolution=0.15")
          for a in ("--set", kv)], check=False)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["frames_processed"] in (8, summary.get("failed_at"))
    assert r.returncode == (0 if summary["status"] == "completed" else 1), r.stderr[-2000:]  # exit codes
    for name in ("config.yaml", "traj_est.txt", "traj.npz", "log.txt"):
        assert (run / name).is_file(), name
    loaded = [ln for ln in (run / "config.yaml").read_text().splitlines() if ln.startswith("# loaded")]
    assert len(loaded) == 1 and "synthetic/evennicer.yaml <- " in loaded[0] \
        and loaded[0].endswith("synthetic/synthetic.yaml")  # the files inherit_from loaded

    cli("eval", str(run), "--quiet", "--set", "eval.mesh_samples=2000", "--set", "eval.depth_views=2",
        "--set", "eval.depth_view_size=16", "--set", "eval.psnr_frames=1")
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["ate_rmse_cm"] >= 0
    # --force starts afresh: no evaluation of the old run may survive next to the new one
    cli("run", "synthetic/tiny", "--out", str(run), "--quiet", "--force", "--set", f"data.path={scene}",
        "--set", "data.num_frames=3", "--set", "output.mesh_resolution=0.15")
    assert not (run / "metrics.json").exists() and not (run / "report.md").exists()
    assert not (run / "plots").exists() or not any((run / "plots").iterdir())  # a run starts it empty
    assert json.loads((run / "summary.json").read_text())["frames_total"] == 3

    plan = json.loads(cli("bench", "smoke", "--out", str(tmp_path / "bench"), "--dry-run", "--json").stdout)
    assert plan["jobs"] >= 2 and not (tmp_path / "bench" / "status.json").exists()

    w = tmp_path / "eventnet.pt"
    cli("train-eventnet", "--data", str(scene), "--out", str(w), "--steps", "2", "--base", "4",
        "--batch", "2", "--scale", "0.5", "--quiet")
    assert w.is_file()

    d = tmp_path / "decoders.pt"
    cli("pretrain-decoders", "--out", str(d), "--presets", "room0", "--seeds", "1000", "--views", "2",
        "--size", "32x24", "--iters-middle", "3", "--iters-fine", "3", "--held-out", "", "--quiet")
    assert d.is_file()


@pytest.mark.slow
def test_demo_tiny_end_to_end(tmp_path):
    out = tmp_path / "demo"
    r = cli("demo", "--tiny", "--out", str(out), "--cache", str(tmp_path / "cache"))
    assert "| method | tau |" in r.stdout
    res = json.loads((out / "results.json").read_text())
    assert [(row["method"], row["tau"]) for row in res["rows"]] == [
        ("NICE-SLAM", 1), ("NICE-SLAM", 5), ("EvenNICER-SLAM", 5)]
    for row in res["rows"]:
        assert (tmp_path / "demo" / os.path.basename(row["run_dir"]) / "metrics.json").is_file()
    assert (out / "trajectories.png").is_file() and (out / "table.md").is_file()
    # a second call reuses the cached scene and the finished runs
    r2 = cli("demo", "--tiny", "--out", str(out), "--cache", str(tmp_path / "cache"), "--json")
    assert json.loads(r2.stdout)["rows"] == res["rows"]


def test_demo_cache_names_tell_the_motion_and_sensor_apart():
    from evennicer.cli.demo import SIZES, scene_name

    smooth = {"preset": "room0", "frames": 16, "width": 64, "height": 48, "seed": 0, "speed": 2.0}
    assert scene_name(smooth) == "room0_64x48_16f_speed2.0_seed0"
    hh = SIZES["default"]["synth"]
    assert scene_name(hh, ["--upsample", "8"]) == "room0_160x90_40f_handheld_kinect_blur_seed0_upsample8"
    assert scene_name(dict(hh, blur=False, sensor="ideal")) == "room0_160x90_40f_handheld_ideal_seed0"
