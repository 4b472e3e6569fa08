"""Events meet a dataset's frames: :func:`attach_events` gives a dataset its ``event_source``
(from ``event_images.h5``, the authors' PNGs or a raw event file), :func:`check_event_source`
checks them before a run.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..config import EventCameraConfig
from ..data.frame import Dataset
from ..errors import ConfigError, DataError
from .event_images_h5 import EventImages
from .event_pngs import list_event_pngs, read_event_png
from .images import integrate
from .raw_readers import H5_SUFFIXES, is_recording, read_events
from .rig import GridWarp, Rig, drop_hot_pixels, rig_from_config

EVENT_IMAGES = "event_images.h5"  # the file name `evennicer events` writes


def _sum_raw(get: Callable[[int], np.ndarray], a: int, b: int, shape: tuple[int, int]) -> np.ndarray:
    """Sum of raw event images a+1..b (events of the raw frames after a up to b)."""
    out = np.zeros((2, *shape), np.int32)
    for k in range(a + 1, b + 1):
        out += get(k)
    return out


def attach_events(dataset: Dataset, path: str | Path | None = None, topic: str | None = None, *,
                  rig: EventCameraConfig | None = None, rgbd_every: int = 1) -> Dataset:
    """Give ``dataset`` an ``event_source(i) -> (2, h, w)`` for its frames and return it.

    ``path``: an ``event_images.h5``, a folder holding one (what ``evennicer events`` writes
    into ``<dataset>/events/``) or the authors' PNGs (not both), or a raw event file or
    recording (a ROS bag: its dvs_msgs/EventArray ``topic``, default its only one; AEDAT4),
    integrated over (t_{i-1}, t_i] between the dataset's timestamps; default
    ``dataset.default_events_path`` where the reader has one (RPG), else
    ``dataset.root / "events" / "event_images.h5"``. A reader may list and read its PNG folder
    itself (``list_event_files(folder)``, ``read_event_file(path)``: the RPG layout). A
    recording must come from a sensor of the frames' raw size (events are used on the frames'
    own grid).

    Frames and events are matched by time, never by position: an ``event_images.h5`` with
    timestamps is looked up by each frame's timestamp (a frame without an event image within
    1 ms is an error), so frames the dataset drops (TUM's association, start/stride) get the
    sum over every event image since the previous kept frame. PNGs carry no time and follow the
    dataset's ``frame_ids`` (positions in its raw frame list). Frame 0 gets zeros.

    Event images at the sensor's raw size go through the frames' own preparation
    (``Dataset.prepare_events``: undistortion, crop, area *mean* to the frame grid, so that a
    value stays a count per sensor pixel whatever ``camera.resize``); images that
    ``evennicer events`` simulated on the prepared frames (``frame_grid = "prepared"`` in the
    file) are used as they are.

    ``rig``: the event camera (``event_camera`` config section; None = the defaults, the
    co-located camera above, bit for bit). A raw stream's hot pixels are dropped, its times
    moved onto the frames' clock (+ ``time_offset``), and an offset camera's images warped onto
    the frame grid (:class:`~evennicer.events.rig.GridWarp`) through the depth of the latest RGB-D
    frame, ``(i // rgbd_every) * rgbd_every`` (``events.rgbd_every``: no hidden depth is read), or
    a plane; ``dataset.event_coverage(i)`` then gives the frame pixels the event camera sees.
    Stored event images (HDF5, PNGs) are on the frames' grid and clock already: a rig other than
    the defaults is refused for them."""
    root = dataset.root
    default = path is None
    if path is None:
        path = dataset.default_events_path  # a reader's own layout (RPG)
    if path is None:
        if root is None:
            raise DataError("attach_events: dataset has no root folder; pass the event path")
        path = Path(root) / "events" / EVENT_IMAGES
    path = Path(path)
    if not path.exists():
        hint = dataset.events_hint
        if default and hint:
            raise DataError(f"{path}: no event images ({hint})")
        if default:
            raise DataError(f"{path}: no event images; simulate them with `evennicer events {root}` "
                            "(or set data.events_path to a recording's events)")
        raise DataError(f"{path}: data.events_path does not exist (expected an event_images.h5, a "
                        "folder of event PNGs, a raw event file, a ROS bag or an AEDAT4 file)")
    if path.is_dir() and (path / EVENT_IMAGES).is_file():
        if list_event_pngs(path):
            raise DataError(f"{path}: holds both {EVENT_IMAGES} and event PNGs; set "
                            f"data.events_path to {path / EVENT_IMAGES} or to a folder of PNGs only")
        path = path / EVENT_IMAGES
    raw = dataset.raw_camera
    raw_hw = (int(raw.height), int(raw.width))
    out_hw = (int(dataset.camera.height), int(dataset.camera.width))
    n = len(dataset)
    ts = np.asarray(dataset.timestamps, dtype=np.float64)
    src_hw = raw_hw
    prepared = False

    if path.is_dir() and not is_recording(path):
        # a reader with its own PNG layout (RPG: *.png, RGB = [pos, neg, 0]) lists and reads them
        own = dataset.list_event_files(path)
        files, read_png = ((own, dataset.read_event_file) if own is not None
                           else (list_event_pngs(path), read_event_png))
        raw_ids = _frame_ids(dataset)
        need = int(raw_ids.max()) if n else 0
        if len(files) < need:
            raise DataError(f"{path}: {len(files)} event PNGs, expected at least {need} "
                            "(one per frame pair)")

        def get_raw(k: int) -> np.ndarray:
            return read_png(files[k - 1])

        raw_source = "png"
    elif path.suffix.lower() in H5_SUFFIXES and _is_event_images_h5(path):
        imgs = EventImages(path)
        prepared = imgs.attrs.get("frame_grid") == "prepared"
        src_hw = out_hw if prepared else raw_hw
        if imgs.timestamps is not None and len(imgs.timestamps) == len(imgs):
            raw_ids = match_timestamps(imgs.timestamps, ts, path)
        else:
            raw_ids = _frame_ids(dataset)
            need = int(raw_ids.max()) + 1 if n else 0
            if len(imgs) < need:
                raise DataError(f"{path}: {len(imgs)} event images, expected at least {need} "
                                "(one per frame)")
        get_raw = imgs.__getitem__
        raw_source = "h5"
    else:
        rg = rig_from_config(rig or EventCameraConfig(), dataset.raw_camera)
        sensor_hw = (int(rg.camera.height), int(rg.camera.width))
        ev, n_hot = drop_hot_pixels(_read_raw(path, sensor_hw, topic, rg.colocated), rg)
        raw_source = "raw"
        dataset.event_info = {"path": path, "kind": "raw", "t": ev.t, "time_offset": rg.time_offset,
                              "pixels": sensor_hw[0] * sensor_hw[1], "hot_pixels": n_hot}
        warp = None if rg.colocated else _warp(dataset, rg, max(1, int(rgbd_every)))
    if raw_source != "raw" and rig is not None and rig != EventCameraConfig():
        raise ConfigError(f"{path}: event_camera: a rig applies to a raw event stream (events.h5, "
                          "a bag, AEDAT4); stored event images are on the frames' grid and clock "
                          "already (expected the event_camera defaults)")

    def prepare(c: np.ndarray) -> np.ndarray:
        if c.shape[-2:] != src_hw:
            what = "the prepared frames" if prepared else "the dataset's raw frames"
            raise DataError(f"{path}: event images are {c.shape[-1]}x{c.shape[-2]}, {what} are "
                            f"{src_hw[1]}x{src_hw[0]}")
        return c if prepared else dataset.prepare_events(c)

    def source(i: int) -> np.ndarray:
        if i == 0:
            return np.zeros((2, *out_hw), np.int32)
        if raw_source == "raw":
            off = rg.time_offset  # t_event = t_rgb - time_offset
            c = integrate(ev.x, ev.y, ev.t, ev.p, ts[i - 1] - off, ts[i] - off, sensor_hw[0],
                          sensor_hw[1], right=True)
            if warp is not None:
                return warp(i)(c)
        else:
            c = _sum_raw(get_raw, int(raw_ids[i - 1]), int(raw_ids[i]), src_hw)
        return prepare(c)

    dataset.event_source = source
    if raw_source != "raw":
        dataset.event_info = {"path": path, "kind": raw_source}
    return dataset


def _read_raw(path: Path, raw_hw: tuple[int, int], topic: str | None, colocated: bool = True):
    """A raw event file or recording, checked against the event sensor's size ``raw_hw`` (the
    frames' raw size for the co-located camera). A recording states its sensor size, which must
    be that one."""
    size, pixels = (("the frames are", "the frames'") if colocated
                    else ("event_camera.width/height say", "event_camera's"))
    hint = ("expected an event camera of the frames' size, or a rig calibration in event_camera"
            if colocated else "expected the event camera's own size")
    if not is_recording(path):
        return read_events(path, height=raw_hw[0], width=raw_hw[1], topic=topic)
    ev = read_events(path, topic=topic)
    if ev.height is not None and ev.width is not None and (ev.height, ev.width) != raw_hw:
        raise DataError(f"{path}: events from a {ev.width}x{ev.height} sensor, {size} "
                        f"{raw_hw[1]}x{raw_hw[0]} ({hint})")
    if len(ev) and (int(ev.x.max()) >= raw_hw[1] or int(ev.y.max()) >= raw_hw[0]):
        raise DataError(f"{path}: events up to (x={int(ev.x.max())}, y={int(ev.y.max())}) lie outside "
                        f"{pixels} {raw_hw[1]}x{raw_hw[0]} pixels (the recording states no sensor size)")
    return ev


def _warp(dataset: Dataset, rig: Rig, tau: int):
    """``i -> GridWarp`` of frame i (depth of frame (i // tau) * tau, or the plane), the last one
    cached; sets ``dataset.coverage_source``."""
    grid = dataset.camera
    cache: dict[int, GridWarp] = {}

    def warp(i: int) -> GridWarp:
        key = -1 if rig.warp_depth == "plane" else (i // tau) * tau
        if key not in cache:
            depth = (np.full((grid.height, grid.width), rig.plane_depth) if key < 0
                     else dataset.depth(key))
            cache.clear()
            cache[key] = GridWarp(grid, rig, depth)
        return cache[key]

    dataset.coverage_source = lambda i: warp(i).coverage
    return warp


def check_event_source(dataset: Dataset, sample: int = 8) -> list[str]:
    """Before a run: the events attached by :func:`attach_events` cover the frames' time span
    (raw recordings: at least 90 % of it) and are not far too few (on average at least
    max(1, 1e-4 x pixels) events per frame interval; stored images: over a sample of frames).
    Raises DataError naming the event file; returns lines worth logging."""
    info = dataset.event_info
    n = len(dataset)
    if info is None or n < 2:
        return []
    path = info["path"]
    ts = np.asarray(dataset.timestamps, dtype=np.float64)
    raw = dataset.raw_camera
    need = max(1.0, 1e-4 * raw.height * raw.width)
    notes = []
    if info["kind"] == "raw":
        need = max(1.0, 1e-4 * info["pixels"])
        off = float(info["time_offset"])
        t = info["t"] + off if off else info["t"]  # on the frames' clock
        if off:
            notes.append(f"event clock: {off:+.6f} s (event_camera.time_offset)")
        if info["hot_pixels"]:
            notes.append(f"hot pixels: the events of {info['hot_pixels']} event-sensor pixels dropped")
        t0, t1 = float(ts[0]), float(ts[-1])
        e0, e1 = (float(t[0]), float(t[-1])) if len(t) else (np.nan, np.nan)
        span = t1 - t0
        cover = (min(e1, t1) - max(e0, t0)) / span if span > 0 else 1.0
        if not cover >= 0.9:
            raise DataError(f"{path}: events span {e0:.6f}-{e1:.6f} s, the frames {t0:.6f}-{t1:.6f} s "
                            f"({max(cover, 0.0):.0%} covered); expected events over the frames' time "
                            "span (the same clock, in seconds; event_camera.time_offset moves the "
                            "event clock)")
        inside = int(np.searchsorted(t, t1, side="right") - np.searchsorted(t, t0, side="right"))
        per = inside / (n - 1)
        what = "events per frame interval"
    else:
        ids = sorted({int(round(k)) for k in np.linspace(1, n - 1, min(sample, n - 1))})
        per = float(np.mean([np.abs(dataset.event_source(i)).sum() for i in ids]))
        what = f"events per frame on {len(ids)} frames checked"
    if per < need:
        raise DataError(f"{path}: {per:.3g} {what}, expected at least {need:.3g} (far too few "
                        "events for these frames; the wrong recording, or a wrong contrast "
                        "threshold?)")
    return notes + [f"events checked: {path} ({per:.3g} {what})"]


def _frame_ids(dataset) -> np.ndarray:
    ids = dataset.frame_ids
    return np.arange(len(dataset), dtype=np.int64) if ids is None else np.asarray(ids, np.int64)


def match_timestamps(image_ts: np.ndarray, frame_ts: np.ndarray, path: Path | str,
                     tol: float = 1e-3) -> np.ndarray:
    """Position (N,) int64 in ``image_ts`` (M,) of each frame time ``frame_ts`` (N,), seconds:
    the nearest event image, which must lie within ``tol``; else a one-line DataError."""
    image_ts = np.asarray(image_ts, dtype=np.float64)
    frame_ts = np.asarray(frame_ts, dtype=np.float64)
    if len(image_ts) == 0:
        raise DataError(f"{path}: no event images")
    order = np.argsort(image_ts, kind="stable")
    srt = image_ts[order]
    j = np.clip(np.searchsorted(srt, frame_ts), 1, len(srt) - 1) if len(srt) > 1 else \
        np.zeros(len(frame_ts), np.int64)
    if len(srt) > 1:
        j = np.where(np.abs(srt[j - 1] - frame_ts) <= np.abs(srt[j] - frame_ts), j - 1, j)
    bad = np.flatnonzero(np.abs(srt[j] - frame_ts) > tol)
    if bad.size:
        k = int(bad[0])
        raise DataError(f"{path}: no event image at the time of frame {k} (t = {frame_ts[k]:.6f} s; "
                        f"{bad.size} frames unmatched within {tol * 1e3:g} ms); were the events "
                        "simulated from this dataset's frames?")
    return order[j].astype(np.int64)


def _is_event_images_h5(path: Path) -> bool:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return "counts" in f
    except OSError:
        raise DataError(f"{path}: cannot open HDF5 (truncated or not HDF5)") from None
