"""``evennicer events`` on a tiny Replica-layout folder and on a real synthetic scene."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from evennicer.cli.main import main
from evennicer.events.event_images_h5 import EventImages
from evennicer.events.event_pngs import list_event_pngs, read_event_png
from evennicer.events.images import integrate
from evennicer.events.intensity import log_intensity
from evennicer.events.pairs import pair_counts
from evennicer.events.raw_readers import read_events


def replica_folder(root: Path, n=6, h=48, w=64) -> list[np.ndarray]:
    """A moving sinusoid written as Replica-layout JPEG frames (+ depth and traj.txt)."""
    res = root / "results"
    res.mkdir(parents=True)
    frames = []
    for i in range(n):
        u = np.arange(w)[None, :] - 2.0 * i
        g = 0.5 + 0.4 * np.sin(u / 4.0) * np.cos(np.arange(h)[:, None] / 9.0)
        rgb = np.round(np.repeat(g[..., None], 3, -1) * 255).astype(np.uint8)
        cv2.imwrite(str(res / f"frame{i:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(res / f"depth{i:06d}.png"), np.full((h, w), 6553, np.uint16))
        frames.append(rgb)
    np.savetxt(root / "traj.txt", np.tile(np.eye(4).ravel(), (n, 1)))
    return frames


def test_events_cli_stream_writes_h5_images_preview(tmp_path, capsys):
    frames = replica_folder(tmp_path / "seq")
    rc = main(["events", str(tmp_path / "seq"), "--json", "--set", "simulator.refractory=0"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    out = tmp_path / "seq" / "events"
    assert res["frames"] == 6 and res["source"] == "frames" and res["events"] > 100
    for name in ("events.h5", "event_images.h5", "preview.png"):
        assert (out / name).is_file()
    assert cv2.imread(str(out / "preview.png")) is not None
    ev = read_events(out / "events.h5")
    imgs = EventImages(out / "event_images.h5")
    assert len(ev) == res["events"] and len(imgs) == 6
    assert imgs[0].sum() == 0 and "linear" in imgs.attrs["sampling"]
    ts = imgs.timestamps
    for i in range(1, 6):
        c = imgs[i]
        # raw events (us timestamps) integrate to the stored image, up to events within 1 us of
        # the interval's ends (the microsecond rounding of the HDF5 can move them across)
        got = integrate(ev.x, ev.y, ev.t, ev.p, ts[i - 1], ts[i], 48, 64, right=True)
        near = int(((np.abs(ev.t - ts[i - 1]) < 1e-6) | (np.abs(ev.t - ts[i]) < 1e-6)).sum())
        assert np.abs(got - c).sum() <= near
        # one interval of a monotone-in-time pixel: counts are the closed form
        d = log_intensity(frames[i]).astype(np.float64) - log_intensity(frames[i - 1])
        assert abs(int(c.sum()) - int(np.floor(np.abs(d) / 0.1).sum())) <= 0.2 * c.sum() + 10
    # exists -> exit 2 without --force
    assert main(["events", str(tmp_path / "seq"), "--quiet"]) == 2
    assert "exist" in capsys.readouterr().err
    assert main(["events", str(tmp_path / "seq"), "--quiet", "--force"]) == 0


def test_events_cli_pairs_and_pngs(tmp_path, capsys):
    frames = replica_folder(tmp_path / "seq", n=4)
    out = tmp_path / "ev"
    rc = main(["events", str(tmp_path / "seq"), "--mode", "pairs", "--png", "--out", str(out), "--quiet",
               "--set", "simulator.c_pos=0.2"])
    assert rc == 0
    assert not (out / "events.h5").exists()
    imgs = EventImages(out / "event_images.h5")
    assert imgs.attrs["mode"] == "pairs" and imgs.attrs["c_pos"] == 0.2
    pngs = list_event_pngs(out / "png")
    assert [p.name for p in pngs] == [f"seq_frame{i:06d}_{i + 1:06d}.png" for i in range(3)]
    for i in range(1, 4):
        expect = pair_counts(frames[i - 1], frames[i], c_pos=0.2, c_neg=0.1)
        np.testing.assert_array_equal(imgs[i], expect)
        np.testing.assert_array_equal(read_event_png(pngs[i - 1]), np.minimum(expect, 255))
    (out / "png" / "seq_frame000009_000010.png").write_bytes(b"stale")
    assert main(["events", str(tmp_path / "seq"), "--mode", "pairs", "--png", "--out", str(out), "--quiet",
                 "--force"]) == 0
    assert len(list_event_pngs(out / "png")) == 3


def test_events_cli_pairs_esim_py_exact(tmp_path, capsys):
    from evennicer.events.intensity import esim_py_log_image
    from evennicer.events.pairs import esim_py_pair

    frames = replica_folder(tmp_path / "seq", n=3)
    out = tmp_path / "ev"
    assert main(["events", str(tmp_path / "seq"), "--mode", "pairs", "--esim-py", "--out", str(out),
                 "--quiet"]) == 0
    imgs = EventImages(out / "event_images.h5")
    assert "esim_py" in imgs.attrs["sampling"]
    for i in (1, 2):
        bgr0 = cv2.cvtColor(frames[i - 1], cv2.COLOR_RGB2BGR)
        bgr1 = cv2.cvtColor(frames[i], cv2.COLOR_RGB2BGR)
        ev = esim_py_pair(esim_py_log_image(bgr0), esim_py_log_image(bgr1))
        np.testing.assert_array_equal(imgs[i], ev.counts())
    assert main(["events", str(tmp_path / "seq"), "--esim-py", "--out", str(out), "--force"]) == 2


def test_simulate_dataset_library_call_matches_the_cli(tmp_path, capsys):
    """The library function the CLI calls: same files, a result object, the caller's config kept."""
    from evennicer.config import SimulatorConfig
    from evennicer.events import simulate_dataset

    replica_folder(tmp_path / "seq", n=4)
    sim = SimulatorConfig(refractory=0.0)
    res = simulate_dataset(tmp_path / "seq", sim, out=tmp_path / "lib", upsample=5, num_frames=3,
                           progress=False)
    assert sim.upsample == 0  # upsample applies to a copy
    assert (res.frames, res.source, res.kind, res.mode) == (3, "frames", "replica", "stream")
    d = res.as_dict()
    assert d["events"] == len(read_events(tmp_path / "lib" / "events.h5")) == res.events > 0
    assert d["files"] == [str(tmp_path / "lib" / n) for n in ("event_images.h5", "preview.png", "events.h5")]
    assert res.summary().startswith(f"3 frames, {res.events} events (stream, frames;")
    assert "upsample 5 has no effect" in res.sampling
    assert main(["events", str(tmp_path / "seq"), "--out", str(tmp_path / "cli"), "--json", "--num-frames",
                 "3", "--upsample", "5", "--set", "simulator.refractory=0"]) == 0
    cli = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in cli.items() if k not in ("seconds", "events_per_s", "out", "files")} == \
        {k: v for k, v in d.items() if k not in ("seconds", "events_per_s", "out", "files")}
    a = EventImages(tmp_path / "lib" / "event_images.h5")
    b = EventImages(tmp_path / "cli" / "event_images.h5")
    for i in range(3):
        np.testing.assert_array_equal(a[i], b[i])
    with pytest.raises(ValueError, match="mode"):
        simulate_dataset(tmp_path / "seq", sim, mode="bogus")


def test_events_cli_bad_dataset(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["events", str(tmp_path / "empty")]) == 2
    assert "not a dataset folder" in capsys.readouterr().err


def test_events_cli_on_generated_synthetic_scene(tmp_path, capsys):
    synth = pytest.importorskip("evennicer.data.synth")
    if not hasattr(synth, "generate"):
        pytest.skip("synthetic generator not available")
    root = synth.generate(synth.BARE, tmp_path / "scene", frames=8, width=64, height=48, progress=False,
                          supersample=1)
    rc = main(["events", str(root), "--json", "--upsample", "3"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["source"] == "scene" and res["samples"] == 1 + 7 * 3
    out = root / "events"
    imgs = EventImages(out / "event_images.h5")
    assert len(imgs) == 8 and (imgs.height, imgs.width) == (48, 64)
    assert sum(int(imgs[i].sum()) for i in range(8)) == res["events"] > 0
    assert (out / "preview.png").is_file() and (out / "events.h5").is_file()
    # the SLAM reader gets the events through attach_events
    from evennicer.config import CameraConfig, DataConfig
    from evennicer.data import SyntheticDataset
    from evennicer.events.attach import attach_events

    ds = attach_events(SyntheticDataset(CameraConfig(), DataConfig(dataset="synthetic", path=str(root))))
    f = ds[3]
    np.testing.assert_array_equal(f.events, imgs[3])


def test_events_cli_on_real_tum_slice_and_attach_raw(tum_slice, tmp_path, capsys):
    out = tmp_path / "ev"
    rc = main(["events", str(tum_slice), "--out", str(out), "--json", "--num-frames", "4"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["kind"] == "tum" and res["frames"] == 4 and (res["height"], res["width"]) == (480, 640)
    assert res["events"] > 1000
    from evennicer.config import load_config
    from evennicer.data import open_dataset
    from evennicer.events.attach import attach_events

    cfg = load_config("tum/fr1_rpy", [f"data.path={tum_slice}"])
    cfg.data.num_frames = 4
    ds = attach_events(open_dataset(cfg.camera, cfg.data), out / "events.h5")
    imgs = EventImages(out / "event_images.h5")
    ts = list(imgs.timestamps)
    assert ds[0].events.sum() == 0
    # a TUM frame keeps its rgb.txt timestamp, so the raw events of (t_{i-1}, t_i] match the
    # stored image of that interval up to microsecond rounding at the ends
    k = ts.index(ds.timestamps[2])
    assert ts.index(ds.timestamps[1]) == k - 1
    ref = ds.prepare_events(imgs[k])  # undistorted and cropped as the frames are
    assert ds[2].events.shape == (2, ds.camera.height, ds.camera.width) == ref.shape
    assert abs(int(ds[2].events.sum()) - int(ref.sum())) <= 0.001 * ref.sum() + 5


def test_bench_replica_reads_the_authors_pngs_or_our_h5_in_the_scene_folder(tmp_path, capsys):
    """`bench replica` gives every run ``data.events_path={root}/<scene>/events``: that folder may
    hold the authors' PNGs or the event_images.h5 that `evennicer events` writes there."""
    from evennicer.bench.suite import expand_jobs, load_suite
    from evennicer.config import CameraConfig, DataConfig
    from evennicer.data import open_dataset
    from evennicer.errors import DataError
    from evennicer.events.attach import attach_events
    from evennicer.events.event_pngs import write_event_pngs

    scene = tmp_path / "room0"
    replica_folder(scene, n=4)
    job = next(j for j in expand_jobs(load_suite("replica"), tmp_path / "bench", root=str(tmp_path))
               if j.scene == "room0" and j.method == "evennicer")
    events_path = dict(o.split("=", 1) for o in job.overrides)["data.events_path"]
    assert Path(events_path) == scene / "events"
    cam = CameraConfig(height=48, width=64, fx=50.0, fy=50.0, cx=31.5, cy=23.5)

    def seen() -> list[np.ndarray]:
        ds = attach_events(open_dataset(cam, DataConfig(dataset="replica", path=str(scene))), events_path)
        return [ds.events(i) for i in range(len(ds))]

    assert main(["events", str(scene), "--mode", "pairs", "--quiet"]) == 0  # ours
    ours = EventImages(scene / "events" / "event_images.h5")
    want = [ours[i] for i in range(4)]
    assert all(w.sum() > 0 for w in want[1:])
    for got, w in zip(seen(), want, strict=True):
        np.testing.assert_array_equal(got, w)
    (scene / "events" / "event_images.h5").rename(tmp_path / "ours.h5")
    write_event_pngs(scene / "events", "room0", want)  # the authors' PNGs instead
    for got, w in zip(seen(), want, strict=True):
        np.testing.assert_array_equal(got, w)
    (tmp_path / "ours.h5").rename(scene / "events" / "event_images.h5")
    with pytest.raises(DataError, match="holds both event_images.h5 and event PNGs"):
        seen()
