"""A raw event stream drives SLAM (issue 24, item 4), tiny: EvenNICER at tau 5
(``synthetic/evennicer_handheld``, rotation-only event odometry on every frame) on a 64x48
hand-held scene of 15 frames, its events from the offset, distorted event camera of
``benchmarks/rig.py`` (80x60, 4 cm beside, 2 degrees, a 10 ms clock offset) read from a ROS bag,
through ``benchmarks/rig_slam.py`` (where the variants are defined once)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

import slam_toy

#: a few iterations and samples (the tiny preset's sizes on the hand-held one)
TINY = ("tracking.iters=3", "tracking.pixels=64", "tracking.ignore_edge_w=4", "tracking.ignore_edge_h=4",
        "rendering.n_samples=8", "rendering.n_surface=4", "mapping.iters=5", "mapping.iters_first=40",
        "mapping.pixels=150", "mapping.color_refine=false", "output.mesh=false")


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread, as the benchmark runs: on the shared 2-core machine two threads thrash
    (this test: 146 s with two, 21 s with one)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)




def test_slam_from_an_offset_cameras_bag_and_a_wrong_calibration_shows(tmp_path):
    """Both runs complete with finite losses and an event loss on the RGB-D frames; the
    calibration came from rig.yaml. The event-only frames 1-4 take the pose event odometry gives
    against frame 0 (its GT pose; no map enters), so their rotation error is the stream's own:
    calibrated 0.3-0.5 deg, with the extrinsic and the clock offset ignored 3-5 deg (measured)."""
    b = slam_toy.load_benchmark("rig_slam")
    scene = b.make_streams(tmp_path, b.in_process_runner, "room0", 15, 64, 48, synth_args=(),
                           colocated=False)
    runs = {v: b.run_variant(tmp_path, scene, v, 0, b.in_process_runner, TINY)
            for v in ("calibrated", "wrong")}
    for out in runs.values():
        assert json.loads((out / "summary.json").read_text())["status"] == "completed"
        rows = list(csv.DictReader((out / "frames.csv").open()))
        assert len(rows) == 15
        rgbd = [r for r in rows if r["rgbd"] == "1" and r["frame"] != "0"]
        assert [r["frame"] for r in rgbd] == ["5", "10"]
        for r in rgbd:
            for c in ("loss", "rgbd_loss", "event_loss", "event_mass_ratio"):
                assert np.isfinite(float(r[c])), (out, r)
            assert float(r["event_loss"]) > 0 and float(r["event_mass_ratio"]) > 0
    cfg = (runs["calibrated"] / "config.yaml").read_text()
    assert "width: 80" in cfg and "time_offset: -0.01" in cfg and "rig.bag" in cfg
    assert "event clock: -0.010000 s" in (runs["calibrated"] / "log.txt").read_text()
    cal = b.event_only_rotation_errors(runs["calibrated"])[:4]
    wrong = b.event_only_rotation_errors(runs["wrong"])[:4]
    assert cal.max() < 1.0 and wrong.mean() > 3 * cal.mean(), (cal, wrong)
