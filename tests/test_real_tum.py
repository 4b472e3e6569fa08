"""The real-data presets on real data: the first 30 frames of TUM fr1/rpy (fast hand-held
rotation, Kinect v1 depth with holes), events simulated on the frames as the run reads them."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from evennicer.cli.main import main as cli_main
from evennicer.events.event_images_h5 import EventImages

pytestmark = pytest.mark.slow


def test_events_on_the_run_grid(tum_slice, tmp_path):
    """`evennicer events --grid run`: event images on the preset's 320x240 grid, stamped with the
    associated frames' times, used by the run as they are."""
    out = tmp_path / "ev"
    rc = cli_main(["events", str(tum_slice), "--out", str(out), "--grid", "run", "--quiet",
                   "--config", "tum/cpu_evennicer_tau3", "--num-frames", "5"])
    assert rc == 0
    imgs = EventImages(out / "event_images.h5")
    assert (len(imgs), imgs.height, imgs.width) == (5, 240, 320)
    assert imgs.attrs["frame_grid"] == "prepared" and imgs[3].sum() > 1000

    from evennicer.config import load_config
    from evennicer.data import open_dataset
    from evennicer.events.attach import attach_events

    cfg = load_config("tum/cpu_evennicer_tau3", [f"data.path={tum_slice}", "data.num_frames=5"])
    ds = attach_events(open_dataset(cfg.camera, cfg.data), out / "event_images.h5")
    np.testing.assert_array_equal(ds[3].events, imgs[3])
    np.testing.assert_allclose(imgs.timestamps, ds.timestamps)


def test_evennicer_preset_completes_30_real_frames_with_finite_losses(tum_300, tmp_path):
    """tum/cpu_evennicer_tau3 on the first 30 frames: completes, every RGB-D frame's loss and its
    RGB-D and event parts are finite, and the estimated bound grew with the
    camera's view (logged, in summary.json). Fewer iterations than the preset's, for CI's time:
    the data path (holes, far depth, growth, events on the run's grid) is the same."""
    ev = tmp_path / "ev"
    assert cli_main(["events", str(tum_300), "--out", str(ev), "--grid", "run", "--quiet",
                     "--config", "tum/cpu_evennicer_tau3", "--num-frames", "30", "--mode", "pairs"]) == 0
    out = tmp_path / "run"
    rc = cli_main(["run", "tum/cpu_evennicer_tau3", "--out", str(out), "--quiet",
                   "--set", f"data.path={tum_300}", "--set", "data.num_frames=30",
                   "--set", f"data.events_path={ev / 'event_images.h5'}",
                   "--set", "mapping.iters_first=60", "--set", "mapping.iters=8",
                   "--set", "tracking.iters=8", "--set", "events.sparse_pixels=200"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["frames_processed"] == 30
    assert summary["bound_source"].startswith("estimated")
    rows = list(csv.DictReader(open(out / "frames.csv")))
    assert len(rows) == 30
    for r in rows[1:]:
        if r["rgbd"] == "1":  # RGB-D frames: tracked against the map, both terms finite
            assert np.isfinite(float(r["loss"])) and np.isfinite(float(r["event_loss"]))
            assert np.isfinite(float(r["rgbd_loss"])) and int(r["n_rays"]) > 0
        else:  # event-only frames keep the event odometry's pose: no map iterations
            assert int(r["iters"]) == 0
    log = (out / "log.txt").read_text()
    assert "grid bound grown" in log and "non-finite" not in log
