"""The rerun viewer: `evennicer view RUN --save x.rrd` and `evennicer run --viz-save` on a tiny run,
read back with rerun's own tools (`rerun rrd verify`, `rerun rrd print`, ``rerun.chunk.RrdReader``)."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_cli import cli

rr = pytest.importorskip("rerun", reason="rerun-sdk (the viz extra) is not installed")

from evennicer.cli.main import main as cli_main  # noqa: E402
from evennicer.errors import DataError  # noqa: E402
from evennicer.eval.viewer import event_rgb, parse_frame_range, pose_error, read_frames_csv  # noqa: E402

N_FRAMES = 12
TAU = 3
ENTITIES = {"/world/trajectory/gt", "/world/trajectory/est", "/world/camera", "/world/camera/rgb",
            "/world/camera/depth", "/world/camera_gt", "/world/mesh", "/events/image", "/render/rgb",
            "/render/depth", "/tracking/loss", "/tracking/event_share", "/error/translation_cm",
            "/error/rotation_deg", "/frames/rgbd"}
RUN_SET = ["events.enabled=true", f"events.rgbd_every={TAU}", "events.scale=0.5", "output.ckpt_every=4"]


def _sets(items):
    return [a for kv in items for a in ("--set", kv)]


def rerun_cli(*args: str) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "rerun_cli", *args], capture_output=True, text=True)
    assert r.returncode == 0, f"rerun {args} failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return r


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> dict:
    """A 64x48, 12-frame synthetic scene with events and an EvenNICER run (tau = 3) on it."""
    root = tmp_path_factory.mktemp("view")
    scene = root / "scene"
    cli("synth", "room0", "--out", str(scene), "--frames", str(N_FRAMES), "--width", "64", "--height", "48",
        "--speed", "2", "--quiet")
    cli("events", str(scene), "--quiet")
    run = root / "run"
    cli("run", "synthetic/tiny", "--out", str(run), "--quiet", *_sets([f"data.path={scene}", *RUN_SET]))
    assert (run / "frames.csv").is_file()  # the per-frame losses the viewer plots
    return {"root": root, "scene": scene, "run": run}


def entity_paths(rrd: Path) -> set[str]:
    out = rerun_cli("rrd", "print", str(rrd)).stdout
    return set(re.findall(r"^Chunk\(\S+\) with \d+ rows \([^)]*\) - (\S+) - ", out, flags=re.M))


def chunks(rrd: Path) -> dict[str, list]:
    """{entity path: [arrow record batch, ...]} of the recording's non-static chunks."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for c in RrdReader(str(rrd)).stream().to_chunks():
        if not c.is_static:
            out.setdefault(c.entity_path, []).append(c.to_record_batch())
    return out


def column(batches: list, name: str) -> list:
    """The rows of column ``name`` over ``batches``, ordered by frame."""
    rows = []
    for rb in batches:
        rows += list(zip(rb.column("frame").to_pylist(), rb.column(name).to_pylist()))
    return [v for _, v in sorted(rows, key=lambda fr: fr[0])]


def frames_of(batches: list) -> list[int]:
    return sorted(f for rb in batches for f in rb.column("frame").to_pylist())


def last_tum_position(path: Path) -> np.ndarray:
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    return np.array([float(x) for x in rows[-1][1:4]])


def test_view_save_holds_every_entity_and_the_run(tiny, tmp_path):
    run = tiny["run"]
    rrd = tmp_path / "x.rrd"
    r = cli("view", str(run), "--save", str(rrd))
    assert "12 frames" in r.stdout and "final mesh" in r.stdout
    rerun_cli("rrd", "verify", str(rrd))
    assert ENTITIES <= entity_paths(rrd)
    z = np.load(run / "traj.npz")
    c = chunks(rrd)
    # the frame timeline holds every processed frame, once per frame for the growing trajectory
    assert frames_of(c["/world/trajectory/est"]) == z["frame_ids"].tolist() == list(range(N_FRAMES))
    strips = column(c["/world/trajectory/est"], "LineStrips3D:strips")
    assert [len(s[0]) for s in strips] == list(range(1, N_FRAMES + 1))  # it grows by one point a frame
    np.testing.assert_allclose(strips[-1][0][-1], last_tum_position(run / "traj_est.txt"), atol=1e-5)
    # sensor time beside the frame index (the synthetic scene's timestamps)
    assert "sensor_time" in c["/world/trajectory/est"][0].schema.names
    # input images on RGB-D frames only; events on every frame
    assert frames_of(c["/world/camera/rgb"]) == list(range(N_FRAMES))  # an image or a clear each frame
    assert frames_of([b for b in c["/world/camera/rgb"] if "Image:buffer" in b.schema.names]) == \
        list(range(0, N_FRAMES, TAU))
    assert frames_of(c["/events/image"]) == list(range(N_FRAMES))
    rgbd = [v[0] for v in column(c["/frames/rgbd"], "Scalars:scalars")]
    assert rgbd == [1.0 if f % TAU == 0 else 0.0 for f in range(N_FRAMES)] == z["rgbd"].astype(float).tolist()
    # the two kept checkpoints (after 8 and 12 frames) rendered at frames 7 and 11; meshes: the
    # checkpoint after 8 frames and the final mesh.ply at the last frame
    assert frames_of(c["/render/rgb"]) == frames_of(c["/render/depth"]) == [7, 11]
    assert frames_of(c["/world/mesh"]) == [7, 11]
    # scalars: the event share is event_loss / loss from frames.csv; errors against the GT
    stats = read_frames_csv(run / "frames.csv")
    want = {f: s["event_loss"] / s["loss"] for f, s in stats.items()
            if math.isfinite(s["event_loss"]) and math.isfinite(s["loss"]) and s["loss"]}
    assert want, "frames.csv has no frame with an event loss"
    got = dict(zip(frames_of(c["/tracking/event_share"]),
                   (v[0] for v in column(c["/tracking/event_share"], "Scalars:scalars"))))
    assert got.keys() == want.keys()
    np.testing.assert_allclose([got[f] for f in want], list(want.values()), rtol=1e-9)
    terr = [v[0] for v in column(c["/error/translation_cm"], "Scalars:scalars")]
    expect = [100 * np.linalg.norm(e[:3, 3] - g[:3, 3]) for e, g in zip(z["est"], z["gt"])]
    np.testing.assert_allclose(terr, expect, atol=1e-9)
    assert "/world/lost" not in c


def test_view_frames_range(tiny, tmp_path):
    run = tiny["run"]
    rrd = tmp_path / "part.rrd"
    cli("view", str(run), "--save", str(rrd), "--frames", "3:7", "--no-maps", "--quiet")
    rerun_cli("rrd", "verify", str(rrd))
    c = chunks(rrd)
    assert frames_of(c["/world/trajectory/est"]) == [3, 4, 5, 6]
    strips = column(c["/world/trajectory/est"], "LineStrips3D:strips")
    est = np.load(run / "traj.npz")["est"]
    np.testing.assert_allclose(strips[0][0][0], est[3, :3, 3], atol=1e-5)  # the strip starts at A
    np.testing.assert_allclose(strips[-1][0][-1], est[6, :3, 3], atol=1e-5)
    assert "/world/mesh" not in c and "/render/rgb" not in c  # --no-maps; the final mesh is at 11
    r = cli("view", str(run), "--save", str(rrd), "--frames", "7:3", check=False)
    assert r.returncode == 2 and "--frames" in r.stderr and r.stderr.strip().count("\n") == 0
    r = cli("view", str(run), "--save", str(rrd), "--frames", "50:60", check=False)
    assert r.returncode == 2 and "no processed frame" in r.stderr and "Traceback" not in r.stderr


def test_view_missing_run_dir_is_one_line_exit_2(tmp_path):
    missing = tmp_path / "nope"
    r = cli("view", str(missing), "--save", str(tmp_path / "x.rrd"), check=False)
    assert r.returncode == 2 and str(missing) in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert not (tmp_path / "x.rrd").exists()


def test_view_without_rerun_says_how_to_install(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    assert cli_main(["view", str(tmp_path), "--save", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err
    assert 'pip install -e ".[viz]"' in err and err.strip().count("\n") == 0


def test_run_viz_save_streams_the_run_and_changes_nothing(tiny, tmp_path):
    run = tmp_path / "live"
    rrd = tmp_path / "live.rrd"
    cli("run", "synthetic/tiny", "--out", str(run), "--quiet", "--viz-save", str(rrd),
        *_sets([f"data.path={tiny['scene']}", *RUN_SET]))
    rerun_cli("rrd", "verify", str(rrd))
    assert ENTITIES <= entity_paths(rrd)
    c = chunks(rrd)
    assert frames_of(c["/world/trajectory/est"]) == list(range(N_FRAMES))
    strips = column(c["/world/trajectory/est"], "LineStrips3D:strips")
    np.testing.assert_allclose(strips[-1][0][-1], last_tum_position(run / "traj_est.txt"), atol=1e-5)
    # live: a render and a mesh at each checkpoint (after 4, 8, 12 frames), then the final mesh.ply
    assert frames_of(c["/render/rgb"]) == [3, 7, 11]
    assert frames_of(c["/world/mesh"]) == [3, 7, 11, 11]
    assert len(frames_of(c["/tracking/loss"])) == N_FRAMES - 1  # frame 0 is not tracked
    # the event share streamed live is the one the run's frames.csv holds
    stats = read_frames_csv(run / "frames.csv")
    want = {f: s["event_loss"] / s["loss"] for f, s in stats.items()
            if math.isfinite(s["event_loss"]) and math.isfinite(s["loss"]) and s["loss"]}
    assert want and frames_of(c["/tracking/event_share"]) == sorted(want)
    np.testing.assert_allclose([v[0] for v in column(c["/tracking/event_share"], "Scalars:scalars")],
                               [want[f] for f in sorted(want)], rtol=1e-4)
    # watching does not change the run: the same trajectory as the run without --viz-save
    a = np.load(tiny["run"] / "traj.npz")["est"]
    b = np.load(run / "traj.npz")["est"]
    np.testing.assert_allclose(b, a, atol=1e-5, rtol=0)


def test_lost_run_has_a_marker_at_frame_n(tiny, tmp_path):
    run = tmp_path / "lost"
    r = cli("run", "synthetic/tiny", "--out", str(run), "--quiet",
            *_sets([f"data.path={tiny['scene']}", "data.num_frames=4", "tracking.lost_max_jump=0.0",
                    "output.mesh=false"]), check=False)
    assert r.returncode == 1  # lost tracking: exit 1
    assert '"lost"' in (run / "summary.json").read_text()
    rrd = tmp_path / "lost.rrd"
    r = cli("view", str(run), "--save", str(rrd))
    assert "lost at frame 1" in r.stdout
    c = chunks(rrd)
    assert frames_of(c["/world/lost"]) == [1]
    assert column(c["/world/lost"], "Points3D:labels") == [["lost: F(1)"]]
    np.testing.assert_allclose(column(c["/world/lost"], "Points3D:positions")[0][0],
                               last_tum_position(run / "traj_est.txt"), atol=1e-5)


def test_frames_csv_reader_and_helpers(tmp_path):
    p = tmp_path / "frames.csv"
    assert read_frames_csv(p) is None
    p.write_text("frame,timestamp,rgbd,iters,loss,rgbd_loss,event_loss,n_rays\n0,0.0,1,0,,,,0\n"
                 "1,0.1,0,3,0.5,nan,0.25,64\n")
    rows = read_frames_csv(p)
    assert rows[1]["event_loss"] == 0.25 and math.isnan(rows[0]["loss"]) and math.isnan(rows[1]["rgbd_loss"])
    p.write_text("frame,timestamp,rgbd,iters,loss\n0,0.0,1,0,x\n")
    with pytest.raises(DataError, match=r"frames.csv: line 2: loss = 'x'"):
        read_frames_csv(p)
    p.write_text("frame,timestamp\n0,0.0\n")
    with pytest.raises(DataError, match="no column loss"):
        read_frames_csv(p)
    assert parse_frame_range("3:7") == (3, 7) and parse_frame_range(":7") == (None, 7)
    assert parse_frame_range("10:") == (10, None)
    for bad in ("7:3", "a:b", "3"):
        with pytest.raises(ValueError):
            parse_frame_range(bad)
    img = event_rgb(np.stack([np.array([[0, 4]]), np.array([[4, 0]])]))  # [neg, pos]
    assert img[0, 0].tolist() == [0, 0, 255] and img[0, 1].tolist() == [255, 0, 0]
    est = np.eye(4)
    gt = np.eye(4)
    gt[:3, 3] = [0.03, 0.0, 0.04]
    gt[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 degrees about z
    dt, dr = pose_error(est, gt)
    assert dt == pytest.approx(5.0) and dr == pytest.approx(90.0)
    assert all(math.isnan(x) for x in pose_error(est, None))


def test_view_of_a_run_still_going(tiny, tmp_path):
    """A run directory before its end: no trajectory files yet, only checkpoints."""
    import shutil

    run = tmp_path / "going"
    shutil.copytree(tiny["run"], run)
    for name in ("traj.npz", "traj_est.txt", "traj_gt.txt", "summary.json", "mesh.ply", "frames.csv"):
        (run / name).unlink(missing_ok=True)
    (run / "ckpt" / "ckpt_000012.pt").unlink()  # as if between the checkpoints after 8 and 12 frames
    rrd = tmp_path / "going.rrd"
    r = cli("view", str(run), "--save", str(rrd))
    assert "still running" in r.stdout and "8 frames" in r.stdout
    rerun_cli("rrd", "verify", str(rrd))
    c = chunks(rrd)
    assert frames_of(c["/world/trajectory/est"]) == list(range(8))
    strips = column(c["/world/trajectory/est"], "LineStrips3D:strips")
    est = np.load(tiny["run"] / "traj.npz")["est"]
    np.testing.assert_allclose(strips[-1][0], est[:8, :3, 3], atol=1e-5)  # the checkpoint's poses
    assert frames_of(c["/world/mesh"]) == frames_of(c["/render/rgb"]) == [7]  # mesh of the checkpoint
    assert "sensor_time" in c["/world/trajectory/est"][0].schema.names


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_web_serves_the_viewer_until_interrupted(tiny, tmp_path):
    import os
    import signal
    import time
    import urllib.request

    web, grpc = _free_port(), _free_port()
    err = open(tmp_path / "view.stderr", "w+")  # a file: a pipe nobody reads can fill and block the server
    p = subprocess.Popen([sys.executable, "-m", "evennicer", "view", str(tiny["run"]), "--web", "--no-maps",
                          "--web-port", str(web), "--grpc-port", str(grpc)],
                         stdout=subprocess.PIPE, stderr=err, text=True,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"),
                         # SIGINT ignored, as in a background job: Ctrl-C must stop it still
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        first = p.stdout.readline()
        assert first.startswith(f"web viewer: http://localhost:{web}/?url=rerun%2Bhttp%3A%2F%2F"), first
        assert f"%3A{grpc}%2Fproxy" in first
        deadline = time.monotonic() + 60
        while "serving" not in p.stdout.readline():
            assert time.monotonic() < deadline and p.poll() is None
        page = urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10).read().decode()
        assert "<html" in page.lower()
    finally:
        p.send_signal(signal.SIGINT)
        try:
            rc = p.wait(timeout=60)  # a loaded 2-core machine took more than 30 s
        except subprocess.TimeoutExpired:
            p.kill()  # no server left behind when the test fails
            p.wait()
            raise
        finally:
            err.seek(0)
            tail = err.read()[-2000:]
            err.close()
    assert rc == 0, tail


def test_run_resume_viz_save_starts_with_the_frames_done_before(tiny, tmp_path):
    import shutil

    run = tmp_path / "resumed"
    shutil.copytree(tiny["run"], run)
    for name in ("traj.npz", "traj_est.txt", "traj_gt.txt", "summary.json", "mesh.ply", "frames.csv"):
        (run / name).unlink()
    (run / "ckpt" / "ckpt_000012.pt").unlink()  # killed after the checkpoint at 8 frames
    rrd = tmp_path / "resumed.rrd"
    cli("run", str(run / "config.yaml"), "--out", str(run), "--resume", "--quiet", "--viz-save", str(rrd))
    c = chunks(rrd)
    assert frames_of(c["/world/trajectory/est"]) == list(range(8, N_FRAMES))
    strips = column(c["/world/trajectory/est"], "LineStrips3D:strips")
    assert len(strips[0][0]) == 9  # frames 0-7 from the checkpoint, then frame 8
    np.testing.assert_allclose(strips[-1][0][-1], last_tum_position(run / "traj_est.txt"), atol=1e-5)


def test_layers_viewer_imports_eval_and_below_and_slam_never_the_viewer():
    import ast

    src = Path(__file__).resolve().parents[1] / "src" / "evennicer"

    def imported(path: Path) -> set[str]:
        out = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                out.add((node.module or "").split(".")[0])
            elif isinstance(node, ast.Import):
                out |= {a.name.split(".")[0] for a in node.names}
        return out

    viewer = imported(src / "eval" / "viewer.py")
    assert not viewer & {"cli", "bench"}, viewer
    for path in (src / "slam").rglob("*.py"):
        assert not imported(path) & {"eval", "cli", "bench", "rerun"}, path
