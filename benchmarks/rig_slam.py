"""A raw event stream from an offset event camera drives SLAM (issue 24, item 4): EvenNICER at
tau = 5 on a hand-held synthetic scene, its events from three sources, on the same scene and seeds.

    python benchmarks/rig_slam.py [--out DIR] [--scene room0] [--width 160] [--height 120]
                                  [--frames 60] [--seeds 0 1 2] [--variants NAME ...]

The scene (``evennicer synth --motion handheld --sensor kinect --blur``) is simulated twice by
``evennicer events --upsample 8``: once for the RGB camera itself (``events/event_images.h5``, the
co-located case), once for the event camera of ``benchmarks/rig.py`` (4 cm / 0.5 cm beside the RGB
camera, rotated 2 degrees, 1.25x the resolution, 1.125x the focal length, radtan distortion, a
-10 ms clock offset: t_event = t_rgb + 10 ms) written as a ROS 1 bag (``rig.bag``) with its
``rig.yaml``. Each variant is ``evennicer run synthetic/evennicer_handheld`` (rotation-only event
odometry on every frame, the sparse event loss on the RGB-D frames), then ``evennicer eval
--no-mesh --no-render``; every step is a ``python -m evennicer`` process at one thread, one at a
time, and is skipped when its output exists (rerun to resume). Variants:

* ``colocated``: the HDF5 event images of the RGB camera itself;
* ``calibrated``: the bag, read with its calibration (``event_camera.calib=rig.yaml``);
* ``wrong``: the bag with the extrinsic and the clock offset ignored (T_rgb_event = I,
  time_offset = 0; intrinsics and lens kept);
* ``no_extrinsic`` / ``no_clock``: only one of the two ignored.

Prints per variant, over the seeds (mean ± std): the ATE RMSE (evo, ``evennicer eval``), its ratio
to the co-located mean, the rotation error of the event-only frames against the last RGB-D frame
(the event odometry's own error, in degrees; median over the frames of a run) and the run's
median event mass ratio (``event_mass_ratio`` of frames.csv, predicted / target event mass of the
event loss at the chosen pose).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

CONFIG = "synthetic/evennicer_handheld"
TAU = 5
EYE = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"
VARIANTS = ("colocated", "calibrated", "wrong", "no_extrinsic", "no_clock")
LABELS = {"colocated": "co-located, HDF5 event images", "calibrated": "offset camera, bag, calibrated",
          "wrong": "bag, extrinsic + clock offset ignored", "no_extrinsic": "bag, extrinsic ignored",
          "no_clock": "bag, clock offset ignored"}

#: runs ``evennicer ARGS...`` and returns its exit code
Runner = Callable[[list[str]], int]


def _rig_bench():
    """benchmarks/rig.py: the offset event camera is defined there, once."""
    spec = importlib.util.spec_from_file_location("bench_rig", Path(__file__).with_name("rig.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def subprocess_runner(args: list[str]) -> int:
    """``python -m evennicer ARGS`` at one thread (OMP and numba)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "evennicer", *args], env=env).returncode


def in_process_runner(args: list[str]) -> int:
    """``evennicer.cli.main.main(ARGS)`` in this process (the tests)."""
    from evennicer.cli.main import main

    return main(args)


def rig_sets(width: int, height: int) -> list[str]:
    """The event camera of ``benchmarks/rig.py`` beside the synthetic RGB camera of that size."""
    from evennicer.data import synth

    return _rig_bench().rig_overrides(width, height, synth.default_camera(width, height).fx)


def variant_sets(variant: str, scene: Path) -> list[str]:
    """The run's ``--set`` lines of ``variant`` (events from ``scene``)."""
    if variant == "colocated":
        return []  # events/event_images.h5, the reader's default
    sets = [f"data.events_path={scene / 'rig.bag'}",
            f"event_camera.calib={scene / 'events_rig' / 'rig.yaml'}"]
    extra = {"calibrated": [], "wrong": [f"event_camera.T_rgb_event={EYE}", "event_camera.time_offset=0"],
             "no_extrinsic": [f"event_camera.T_rgb_event={EYE}"],
             "no_clock": ["event_camera.time_offset=0"]}
    if variant not in extra:
        raise ValueError(f"unknown variant {variant!r} (one of {', '.join(VARIANTS)})")
    return sets + extra[variant]


def make_streams(root: Path, run: Runner, preset: str = "room0", frames: int = 60, width: int = 160,
                 height: int = 120, synth_args: tuple[str, ...] = ("--sensor", "kinect", "--blur"),
                 colocated: bool = True) -> Path:
    """The scene ``root/scene`` and its event streams (skipped where they exist; ``colocated``:
    the RGB camera's own too). Returns the scene folder."""
    scene = root / "scene"
    quiet = ["--quiet"]
    if not (scene / "meta.json").is_file():
        _check(run(["synth", preset, "--out", str(scene), "--motion", "handheld", "--frames",
                    str(frames), "--width", str(width), "--height", str(height), *synth_args,
                    "--force", *quiet]), "synth")
    if colocated and not (scene / "events" / "event_images.h5").is_file():
        _check(run(["events", str(scene), "--upsample", "8", "--force", *quiet]), "events")
    if not ((scene / "events_rig" / "rig.yaml").is_file() and (scene / "rig.bag").is_file()):
        sets = [a for s in rig_sets(width, height) for a in ("--set", s)]
        _check(run(["events", str(scene), "--upsample", "8", "--bag", str(scene / "rig.bag"),
                    "--force", *sets, *quiet]), "events (offset camera)")
    return scene


def run_variant(root: Path, scene: Path, variant: str, seed: int, run: Runner,
                extra: tuple[str, ...] = ()) -> Path:
    """``evennicer run`` + ``eval`` of one variant and seed into ``root/runs/VARIANT/seedS``
    (skipped when its metrics.json exists). ``extra``: more ``--set`` lines (the tests' sizes)."""
    out = root / "runs" / variant / f"seed{seed}"
    if (out / "metrics.json").is_file():
        return out
    sets = [f"data.path={scene}", f"seed={seed}", *variant_sets(variant, scene), *extra]
    rc = run(["run", CONFIG, "--out", str(out), "--force", "--quiet",
              *[a for s in sets for a in ("--set", s)]])
    if rc not in (0, 1):  # 1: lost, still evaluated
        raise SystemExit(f"rig_slam: evennicer run {variant} seed {seed} exited {rc}")
    _check(run(["eval", str(out), "--no-mesh", "--no-render", "--quiet"]), f"eval {out}")
    return out


def _check(rc: int, what: str) -> None:
    if rc != 0:
        raise SystemExit(f"rig_slam: evennicer {what} exited {rc}")


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def event_only_rotation_errors(run_dir: Path, tau: int = TAU) -> np.ndarray:
    """(n,) degrees: for each event-only frame i, the rotation error of its estimated rotation
    relative to the last RGB-D frame k = (i // tau) * tau against the true one,
    angle((R_gt,k^T R_gt,i)^T (R_est,k^T R_est,i)) (what event odometry measured)."""
    d = np.load(run_dir / "traj.npz")
    est, gt = d["est"], d["gt"]
    out = []
    for i in range(len(est)):
        if i % tau == 0:
            continue
        k = (i // tau) * tau
        rel_e = est[k, :3, :3].T @ est[i, :3, :3]
        rel_g = gt[k, :3, :3].T @ gt[i, :3, :3]
        out.append(_angle_deg(rel_g.T @ rel_e))
    return np.asarray(out)


def run_row(run_dir: Path) -> dict:
    """One run's figures: ate_cm, completed, failed_at, rot_deg (median event-only rotation
    error), mass (median event mass ratio)."""
    m = json.loads((run_dir / "metrics.json").read_text())
    ev = m.get("event_term") or {}
    return {"ate_cm": float(m["ate_rmse_cm"]), "completed": bool(m["success"]),
            "failed_at": m.get("failed_at"), "rot_deg": float(np.median(event_only_rotation_errors(run_dir))),
            "mass": ev.get("event_mass_ratio_median"),
            "s_per_frame": float(m.get("seconds_per_frame") or float("nan"))}


def _ms(v: list[float], digits: int = 2) -> str:
    a = np.asarray([x for x in v if x is not None and np.isfinite(x)], np.float64)
    if a.size == 0:
        return "-"
    return f"{a.mean():.{digits}f} ± {a.std():.{digits}f}" if a.size > 1 else f"{a[0]:.{digits}f}"


def table(rows: dict[str, list[dict]]) -> str:
    """The markdown table of ``rows`` (variant -> its runs' :func:`run_row`)."""
    base = rows.get("colocated")
    base_ate = float(np.mean([r["ate_cm"] for r in base])) if base else float("nan")
    lines = ["| events | completed | ATE [cm] | ATE / co-located | event-only rotation error [deg] "
             "| event mass ratio | s/frame |", "|---|---|---|---|---|---|---|"]
    for v, rs in rows.items():
        done = sum(r["completed"] for r in rs)
        lost = ", ".join(f"F({r['failed_at']})" for r in rs if not r["completed"])
        ratio = float(np.mean([r["ate_cm"] for r in rs])) / base_ate
        lines.append(f"| {LABELS[v]} | {done}/{len(rs)}{' ' + lost if lost else ''} | "
                     f"{_ms([r['ate_cm'] for r in rs])} | {ratio:.2f} | {_ms([r['rot_deg'] for r in rs])} | "
                     f"{_ms([r['mass'] for r in rs])} | {_ms([r['s_per_frame'] for r in rs])} |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="/tmp/rig_slam", help="scene, streams and runs (kept; rerun to "
                                                          "resume)")
    p.add_argument("--scene", default="room0")
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    a = p.parse_args()
    root = Path(a.out)
    t0 = time.perf_counter()
    scene = make_streams(root, subprocess_runner, a.scene, a.frames, a.width, a.height)
    rows = {v: [run_row(run_variant(root, scene, v, s, subprocess_runner)) for s in a.seeds]
            for v in a.variants}
    print(f"{a.scene}, hand-held, Kinect depth, blur, {a.width}x{a.height}, {a.frames} frames; "
          f"{CONFIG}, tau {TAU}; seeds {a.seeds}; {time.perf_counter() - t0:.0f} s")
    print("offset event camera: " + ", ".join(f"{k} {v}" for k, v in _rig_bench().RIG.items()))
    print(table(rows))


if __name__ == "__main__":
    main()
