"""Event I/O: readers and their errors, DSEC HDF5, event images, authors' PNGs, attach_events."""

from __future__ import annotations

from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

from evennicer.data.frame import Dataset
from evennicer.errors import DataError
from evennicer.events.attach import attach_events
from evennicer.events.event_images_h5 import EventImages, EventImageWriter, write_event_images_h5
from evennicer.events.event_pngs import event_png_name, read_event_png, write_event_png, write_event_pngs
from evennicer.events.eventset import Events
from evennicer.events.images import area_sum, integrate
from evennicer.events.raw_readers import read_events
from evennicer.events.raw_writers import write_events_h5, write_events_npz
from evennicer.geometry import PinholeCamera


def make_events(n=300, h=12, w=16, seed=0):
    rng = np.random.default_rng(seed)
    return Events(rng.integers(0, w, n), rng.integers(0, h, n), np.sort(rng.random(n)) * 0.5,
                  np.where(rng.random(n) < 0.5, 1, -1), h, w)


def write_text(path: Path, ev: Events) -> None:
    lines = [f"{t:.9f} {x} {y} {int(p > 0)}" for x, y, t, p in zip(ev.x, ev.y, ev.t, ev.p)]
    path.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- the real recording


def test_ecd_sample_loads_every_event_and_integrates_to_polarity_counts(ecd_events):
    n_lines = sum(1 for ln in ecd_events.read_text().splitlines() if ln.strip())
    raw = np.loadtxt(ecd_events)
    ev = read_events(ecd_events, height=180, width=240)
    assert len(ev) == n_lines == len(raw)
    assert len(ev) >= 34633
    np.testing.assert_array_equal(ev.x, raw[:, 1])
    c = integrate(ev.x, ev.y, ev.t, ev.p, ev.t[0], np.nextafter(ev.t[-1], np.inf), 180, 240)
    assert c[1].sum() == (raw[:, 3] == 1).sum()
    assert c[0].sum() == (raw[:, 3] == 0).sum()
    assert c.sum() == len(raw)


# --------------------------------------------------------------------------- formats


def test_text_h5_npz_npy_round_trips(tmp_path):
    ev = make_events()
    write_text(tmp_path / "ev.txt", ev)
    write_events_h5(tmp_path / "ev.h5", ev, 12, 16)
    write_events_npz(tmp_path / "ev.npz", ev)
    rec = np.zeros(len(ev), dtype=[("x", "u2"), ("y", "u2"), ("t", "f8"), ("p", "i1")])
    rec["x"], rec["y"], rec["t"], rec["p"] = ev.x, ev.y, ev.t, ev.p
    np.save(tmp_path / "ev.npy", rec)
    np.save(tmp_path / "ev4.npy", np.stack([ev.x, ev.y, ev.t, ev.p], 1).astype(np.float64))
    for name in ("ev.txt", "ev.h5", "ev.npz", "ev.npy", "ev4.npy"):
        r = read_events(tmp_path / name, height=12, width=16)
        np.testing.assert_array_equal(r.x, ev.x)
        np.testing.assert_array_equal(r.y, ev.y)
        np.testing.assert_array_equal(r.p, ev.p)
        np.testing.assert_allclose(r.t, ev.t, atol=0.51e-6)


def test_h5_is_dsec_layout(tmp_path):
    ev = make_events(n=2000)
    ev.t = np.sort(np.random.default_rng(1).random(2000)) * 0.02 + 0.1
    write_events_h5(tmp_path / "e.h5", ev, 12, 16, t_offset_us=100000)
    with h5py.File(tmp_path / "e.h5") as f:
        t = f["events/t"][()]
        assert f["events/x"].dtype == np.uint16 and f["events/p"].dtype == np.uint8
        assert f["events/t"].compression == "gzip"
        off = int(f["t_offset"][()])
        ms = f["ms_to_idx"][()]
        assert f.attrs["height"] == 12 and f.attrs["width"] == 16
    assert off == 100000
    for m in range(len(ms)):
        i = int(ms[m])
        assert i == len(t) or t[i] >= m * 1000
        assert i == 0 or t[i - 1] < m * 1000
    r = read_events(tmp_path / "e.h5")  # size from the file
    assert (r.height, r.width) == (12, 16)


def test_errors_name_the_file(tmp_path):
    ev = make_events(n=50)
    bad = tmp_path / "unsorted.txt"
    e2 = ev.take(slice(None))
    e2.t = e2.t[::-1].copy()
    write_text(bad, e2)
    with pytest.raises(DataError, match="unsorted.txt: timestamps decrease"):
        read_events(bad)
    r = read_events(bad, sort=True)
    assert np.all(np.diff(r.t) >= 0) and len(r) == 50

    neg = tmp_path / "neg.txt"
    neg.write_text("-0.1 1 1 1\n0.2 1 1 0\n")
    with pytest.raises(DataError, match="neg.txt: .*negative timestamp"):
        read_events(neg)

    out = tmp_path / "out.txt"
    out.write_text("0.1 1 1 1\n0.2 20 1 0\n0.3 2 2 1\n")
    with pytest.raises(DataError, match="out.txt: event 1 .* outside the 16x12 sensor"):
        read_events(out, height=12, width=16)
    assert len(read_events(out, height=12, width=16, clip=True)) == 2

    empty = tmp_path / "empty.txt"
    empty.write_text("")
    with pytest.raises(DataError, match="empty.txt: event file is empty"):
        read_events(empty)
    comments = tmp_path / "comments.txt"
    comments.write_text("# nothing\n")
    with pytest.raises(DataError, match="no events"):
        read_events(comments)

    cols = tmp_path / "cols.txt"
    cols.write_text("0.1 1 1 1\n0.2 1 1\n")
    with pytest.raises(DataError, match="cols.txt:2: expected 4 values"):
        read_events(cols)

    pol = tmp_path / "pol.txt"
    pol.write_text("0.1 1 1 2\n")
    with pytest.raises(DataError, match="polarity"):
        read_events(pol)

    h5 = tmp_path / "trunc.h5"
    write_events_h5(h5, make_events(n=20000), 12, 16)
    data = h5.read_bytes()
    h5.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="trunc.h5: cannot"):
        read_events(h5)

    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.zeros(3)
    with pytest.raises(DataError, match="foreign.h5: expected DSEC layout"):
        read_events(foreign)
    with pytest.raises(DataError, match="missing"):
        read_events(tmp_path / "nope.txt")


def test_failed_write_leaves_no_file(tmp_path):
    target = tmp_path / "event_images.h5"
    with pytest.raises(RuntimeError):
        with EventImageWriter(target, np.arange(3.0), 4, 5) as wr:
            wr.write(0, np.zeros((2, 4, 5)))
            raise RuntimeError("killed")
    assert not target.exists() and not list(tmp_path.iterdir())


# --------------------------------------------------------------------------- event images


def test_event_images_h5_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    counts = rng.integers(0, 400, (4, 2, 6, 8)).astype(np.int32)
    counts[0] = 0
    write_event_images_h5(tmp_path / "ei.h5", counts, np.arange(4) / 30.0, {"c_pos": 0.1, "mode": "stream"})
    r = EventImages(tmp_path / "ei.h5")
    assert len(r) == 4 and (r.height, r.width) == (6, 8)
    assert r.attrs["mode"] == "stream" and r.attrs["c_pos"] == 0.1
    np.testing.assert_allclose(r.timestamps, np.arange(4) / 30.0)
    for i in range(4):
        np.testing.assert_array_equal(r[i], counts[i])
        assert r[i].dtype == np.int32


def test_png_round_trip_and_channel_layout(tmp_path):
    rng = np.random.default_rng(3)
    c = rng.integers(0, 70, (2, 5, 7)).astype(np.int32)
    p = tmp_path / event_png_name("room0", 0)
    assert p.name == "room0_frame000000_000001.png"
    write_event_png(p, c)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)  # B, G, R
    np.testing.assert_array_equal(raw[..., 0], c[1])  # B = positive
    np.testing.assert_array_equal(raw[..., 1], c[0])  # G = negative
    assert raw[..., 2].max() == 0
    np.testing.assert_array_equal(read_event_png(p), c)
    over = c.copy()
    over[1, 0, 0] = 300
    write_event_png(p, over)
    assert read_event_png(p)[1, 0, 0] == 255  # clipped, not wrapped


def test_write_event_pngs_n_minus_one_files(tmp_path):
    counts = np.random.default_rng(4).integers(0, 9, (5, 2, 3, 4)).astype(np.int32)
    files = write_event_pngs(tmp_path / "png", "scene", counts)
    assert [f.name for f in files] == [f"scene_frame{i:06d}_{i + 1:06d}.png" for i in range(4)]
    for i, f in enumerate(files):
        np.testing.assert_array_equal(read_event_png(f), counts[i + 1])


# --------------------------------------------------------------------------- attach_events


class MemDataset(Dataset):
    """A frame-less reader with the real preparation steps (undistortion, crop, resize)."""

    def __init__(self, root: Path, n=6, h=12, w=16, frame_ids=None, crop_edge=0, out_hw=None,
                 distortion=(), timestamps=None):
        raw = PinholeCamera(h, w, 10.0, 10.0, w / 2 - 0.5, h / 2 - 0.5, tuple(distortion))
        super().__init__(raw, crop_edge, list(out_hw) if out_hw else None)
        self.root = root
        self.frame_ids = np.arange(n) if frame_ids is None else np.asarray(frame_ids)
        self.timestamps = (self.frame_ids / 10.0 if timestamps is None
                           else np.asarray(timestamps, np.float64))


def make_ds(root, **kw):
    return MemDataset(root, **kw)


def test_attach_events_h5_default_path_stride_crop_resize(tmp_path):
    rng = np.random.default_rng(5)
    counts = rng.integers(0, 5, (7, 2, 12, 16)).astype(np.int32)
    counts[0] = 0
    write_event_images_h5(tmp_path / "events" / "event_images.h5", counts, np.arange(7) / 10.0)
    ds = attach_events(make_ds(tmp_path, n=7))
    for i in range(7):
        np.testing.assert_array_equal(ds.event_source(i), counts[i])
    ds = attach_events(make_ds(tmp_path, frame_ids=[1, 3, 6]))  # start 1, uneven stride
    assert ds.event_source(0).sum() == 0
    np.testing.assert_array_equal(ds.event_source(1), counts[2] + counts[3])
    np.testing.assert_array_equal(ds.event_source(2), counts[4:7].sum(0))
    ds = attach_events(make_ds(tmp_path, n=7, crop_edge=2))
    got = ds.event_source(3)
    assert got.shape == (2, 8, 12) and got.dtype == np.int32
    np.testing.assert_array_equal(got, counts[3][:, 2:-2, 2:-2])
    # resized: an area *mean*, a count per sensor pixel (a sum would be 4x here)
    ds = attach_events(make_ds(tmp_path, n=7, crop_edge=2, out_hw=(4, 6)))
    got = ds.event_source(3)
    assert got.shape == (2, 4, 6) and got.dtype == np.float32
    np.testing.assert_allclose(got, area_sum(counts[3][:, 2:-2, 2:-2], 4, 6) / 4.0, rtol=1e-5)


def test_attach_events_by_timestamp_with_dropped_frames(tmp_path):
    """TUM's association drops frames: frame i of the dataset is not event image i. The events
    of a kept frame are the sum since the previous kept frame, found by time."""
    counts = np.random.default_rng(8).integers(0, 5, (8, 2, 12, 16)).astype(np.int32)
    counts[0] = 0
    t_img = 100.0 + np.arange(8) / 30.0
    write_event_images_h5(tmp_path / "ev.h5", counts, t_img)
    keep = [0, 1, 4, 5, 7]  # raw frames 2, 3 and 6 dropped
    ds = attach_events(make_ds(tmp_path, n=5, frame_ids=np.arange(5), timestamps=t_img[keep]),
                       tmp_path / "ev.h5")  # frame_ids deliberately wrong: time decides
    np.testing.assert_array_equal(ds.event_source(2), counts[2:5].sum(0))
    np.testing.assert_array_equal(ds.event_source(4), counts[6] + counts[7])
    with pytest.raises(DataError, match="no event image at the time of frame 0"):
        attach_events(make_ds(tmp_path, n=3, timestamps=t_img[:3] + 1000.0), tmp_path / "ev.h5")


def test_attach_events_undistorted_with_the_frames(tmp_path):
    """Event images at the raw sensor size are undistorted exactly as the depth frames are."""
    counts = np.zeros((3, 2, 12, 16), np.int32)
    counts[1, 1, 1:3, 1:3] = 7  # event pixels near a corner, where distortion moves them
    write_event_images_h5(tmp_path / "ev.h5", counts, np.arange(3) / 10.0)
    dist = (0.8, 0.0, 0.0, 0.0, 0.0)
    ds = attach_events(make_ds(tmp_path, n=3, distortion=dist), tmp_path / "ev.h5")
    got = ds.event_source(1)
    marker = np.zeros((12, 16), np.float32)
    marker[1:3, 1:3] = 7
    want = cv2.remap(marker, *ds._maps, cv2.INTER_NEAREST)
    np.testing.assert_array_equal(got[1], want)
    assert got[1].sum() > 0 and not np.array_equal(got[1], marker)


def test_attach_events_png_folder_and_raw_file(tmp_path):
    counts = np.random.default_rng(6).integers(0, 5, (4, 2, 12, 16)).astype(np.int32)
    counts[0] = 0
    write_event_pngs(tmp_path / "png", "s", counts)
    ds = attach_events(make_ds(tmp_path, n=4), tmp_path / "png")
    for i in range(4):
        np.testing.assert_array_equal(ds.event_source(i), counts[i])
    ev = make_events(n=400)
    write_events_h5(tmp_path / "raw.h5", ev, 12, 16)
    ds = attach_events(make_ds(tmp_path, n=6), tmp_path / "raw.h5")
    total = sum(ds.event_source(i) for i in range(6))
    t_us = np.rint(ev.t * 1e6) * 1e-6
    assert total.sum() == ((t_us > 0.0) & (t_us <= 0.5)).sum()
    with pytest.raises(DataError, match="expected at least"):
        attach_events(make_ds(tmp_path, n=9), tmp_path / "png")
