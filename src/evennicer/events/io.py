"""Event data I/O: raw event files, stored event images, the authors' PNG event images, and
:func:`attach_events`, which gives a dataset its ``event_source``.

Raw events (:func:`read_events`): ECD text (``t x y p`` per line, t in seconds, p 0/1), DSEC-layout
HDF5 (``events/{x,y,t,p}`` with t in microseconds relative to ``t_offset``, ``ms_to_idx``), NumPy
``.npz`` (arrays x, y, t, p) or ``.npy`` (a structured array with fields x, y, t, p, or an
(N, 4) array with columns x, y, t, p). In ``.npy``/``.npz`` a float ``t`` is seconds and an
integer ``t`` is microseconds. Polarities 0/1 or -1/+1 become int8 -1/+1.

Bad input raises a one-line :class:`DataError` naming the file: an empty file, negative or
non-finite timestamps, timestamps that decrease (``sort=True`` sorts them, stably, for callers of
:func:`read_events`), coordinates outside the sensor when its size is known (``clip=True`` drops
those events), negative or
non-integer coordinates, polarities other than 0/1/-1, a truncated or foreign HDF5.

Stored event images (``events/event_images.h5``): dataset ``counts`` (N, 2, H, W) int32 (entry i =
events in (t_{i-1}, t_i], entry 0 = zeros), dataset ``timestamps`` (N,) float64 s, attributes
``c_pos``, ``c_neg``, ``mode``, ``sampling`` and the other simulator settings.

Authors' PNGs (reference section 9.2): ``<scene>_frame%06d_%06d.png`` for the pair (i, i+1),
written with cv2 so the file's B = positive, G = negative, R = 0, uint8 (counts above 255 are
clipped, where the original wrapped); reading gives (2, H, W) int32 [neg, pos]. N frames have
N - 1 files; frame 0 gets zeros.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from ..runs import atomic_path
from .eventset import Events
from .images import integrate

H5_SUFFIXES = (".h5", ".hdf5", ".hdf")


# --------------------------------------------------------------------------- raw events: read


def read_events(path: str | Path, *, height: int | None = None, width: int | None = None,
                sort: bool = False, clip: bool = False) -> Events:
    """Read a raw event file (ECD text, DSEC HDF5, .npy, .npz) -> :class:`Events` (sorted by t).

    height/width: the sensor size, if known (an HDF5 written by us stores it). ``sort``: sort
    unsorted timestamps instead of failing. ``clip``: drop events outside the sensor instead of
    failing."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: event file is missing")
    if p.stat().st_size == 0:
        raise DataError(f"{p}: event file is empty")
    suf = p.suffix.lower()
    if suf in H5_SUFFIXES:
        x, y, t, pol, h, w = _read_h5(p)
    elif suf == ".npz":
        x, y, t, pol = _read_npz(p)
        h = w = None
    elif suf == ".npy":
        x, y, t, pol = _read_npy(p)
        h = w = None
    else:
        x, y, t, pol = _read_text(p)
        h = w = None
    height = height if height is not None else h
    width = width if width is not None else w
    return _validated(p, x, y, t, pol, height, width, sort, clip)


def _read_text(p: Path):
    """ECD ``t x y p`` lines; ``#`` comment lines are skipped."""
    try:
        text = p.read_text()
    except UnicodeDecodeError:
        raise DataError(f"{p}: not a text event file (expected 't x y p' lines, or .h5/.npy/.npz)") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise DataError(f"{p}: no events (expected 't x y p' lines)")
    body = "\n".join(lines)
    try:
        vals = np.array(body.split(), dtype=np.float64)
    except ValueError:
        vals = None
    if vals is None or vals.size != 4 * len(lines):
        _first_bad_text_line(p, text)
    a = vals.reshape(-1, 4)
    return a[:, 1], a[:, 2], a[:, 0], a[:, 3]


def _first_bad_text_line(p: Path, text: str) -> None:
    for ln, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != 4:
            raise DataError(f"{p}:{ln}: expected 4 values 't x y p', got {len(parts)}")
        try:
            [float(v) for v in parts]
        except ValueError:
            raise DataError(f"{p}:{ln}: expected numbers 't x y p', got {s[:60]!r}") from None
    raise DataError(f"{p}: cannot parse events")  # pragma: no cover


def _read_npz(p: Path):
    try:
        with np.load(p) as z:
            missing = [k for k in ("x", "y", "t", "p") if k not in z.files]
            if missing:
                raise DataError(f"{p}: missing arrays {', '.join(missing)} (expected x, y, t, p)")
            x, y, t, pol = (np.asarray(z[k]) for k in ("x", "y", "t", "p"))
    except (OSError, ValueError) as e:
        raise DataError(f"{p}: cannot read .npz ({str(e).splitlines()[0]})") from None
    if not (len(x) == len(y) == len(t) == len(pol)):
        raise DataError(f"{p}: arrays x, y, t, p have different lengths")
    return x, y, _t_seconds(t), pol


def _read_npy(p: Path):
    try:
        a = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise DataError(f"{p}: cannot read .npy ({str(e).splitlines()[0]})") from None
    if a.dtype.names:
        missing = [k for k in ("x", "y", "t", "p") if k not in a.dtype.names]
        if missing:
            raise DataError(f"{p}: structured array lacks fields {', '.join(missing)}")
        return a["x"], a["y"], _t_seconds(a["t"]), a["p"]
    if a.ndim != 2 or a.shape[1] != 4:
        raise DataError(f"{p}: expected a structured array (x, y, t, p) or an (N, 4) array "
                        f"with columns x, y, t, p, got shape {a.shape}")
    return a[:, 0], a[:, 1], _t_seconds(a[:, 2]), a[:, 3]


def _t_seconds(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t)
    if np.issubdtype(t.dtype, np.integer):
        return t.astype(np.float64) * 1e-6
    return t.astype(np.float64)


def _read_h5(p: Path):
    import h5py

    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise DataError(f"{p}: cannot open HDF5 (truncated or not HDF5: {str(e).splitlines()[0]})") from None
    try:
        with f:
            g = f.get("events")
            if g is None or not all(k in g for k in ("x", "y", "t", "p")):
                raise DataError(f"{p}: expected DSEC layout with datasets events/x, events/y, "
                                "events/t (us), events/p")
            x, y, t_us, pol = (np.asarray(g[k][()]) for k in ("x", "y", "t", "p"))
            t_off = int(np.asarray(f["t_offset"][()]).item()) if "t_offset" in f else 0
            h = int(f.attrs["height"]) if "height" in f.attrs else None
            w = int(f.attrs["width"]) if "width" in f.attrs else None
    except OSError as e:
        raise DataError(f"{p}: cannot read HDF5 data (truncated? {str(e).splitlines()[0]})") from None
    if not (len(x) == len(y) == len(t_us) == len(pol)):
        raise DataError(f"{p}: events/x, y, t, p have different lengths")
    t = (t_us.astype(np.int64) + t_off).astype(np.float64) * 1e-6
    return x, y, t, pol, h, w


def _validated(p: Path, x, y, t, pol, height, width, sort: bool, clip: bool) -> Events:
    x = np.asarray(x)
    y = np.asarray(y)
    t = np.asarray(t, dtype=np.float64)
    pol = np.asarray(pol)
    n = len(t)
    if n == 0:
        raise DataError(f"{p}: no events")
    if not np.all(np.isfinite(t)):
        raise DataError(f"{p}: event {int(np.argmin(np.isfinite(t)))} has a non-finite timestamp")
    if t.min() < 0:
        raise DataError(f"{p}: event {int(np.argmax(t < 0))} has a negative timestamp {t.min():g} s")
    for name, v in (("x", x), ("y", y)):
        if np.issubdtype(v.dtype, np.floating) and not np.all(v == np.floor(v)):
            raise DataError(f"{p}: event {int(np.argmax(v != np.floor(v)))}: {name} is not an integer")
        if v.min() < 0:
            raise DataError(f"{p}: event {int(np.argmax(v < 0))}: negative {name} coordinate")
    pv = pol.astype(np.float64)
    bad = ~np.isin(pv, (0.0, 1.0, -1.0))
    if bad.any():
        raise DataError(f"{p}: event {int(np.argmax(bad))}: polarity {pv[bad][0]:g}, expected 0/1 or -1/+1")
    xi = x.astype(np.int64)
    yi = y.astype(np.int64)
    if width is not None and height is not None:
        out = (xi >= width) | (yi >= height)
        if out.any():
            if not clip:
                k = int(np.argmax(out))
                raise DataError(f"{p}: event {k} at (x={xi[k]}, y={yi[k]}) lies outside the "
                                f"{width}x{height} sensor ({int(out.sum())} such events; is "
                                "camera.width/height the event sensor's size?)")
            keep = ~out
            xi, yi, t, pv = xi[keep], yi[keep], t[keep], pv[keep]
            if len(t) == 0:
                raise DataError(f"{p}: no events inside the {width}x{height} sensor")
    elif max(xi.max(), yi.max()) > 65535:
        raise DataError(f"{p}: coordinates above 65535")
    d = np.diff(t)
    if len(d) and d.min() < 0:
        if not sort:
            k = int(np.argmax(d < 0)) + 1
            raise DataError(f"{p}: timestamps decrease at event {k} ({t[k]:.9g} s after {t[k - 1]:.9g} s); "
                            "expected events sorted by time (sort the file by its t column)")
        order = np.argsort(t, kind="stable")
        xi, yi, t, pv = xi[order], yi[order], t[order], pv[order]
    return Events(xi, yi, t, np.where(pv > 0, 1, -1), height, width)


# --------------------------------------------------------------------------- raw events: write


def _ms_to_idx(t_rel_us: np.ndarray) -> np.ndarray:
    n_ms = int(t_rel_us[-1] // 1000) + 2 if len(t_rel_us) else 1
    return np.searchsorted(t_rel_us, np.arange(n_ms, dtype=np.int64) * 1000, side="left").astype(np.uint64)


def _h5_kwargs(compression: str | None) -> dict:
    if compression is None:
        return {}
    if compression == "gzip":
        return {"compression": "gzip", "compression_opts": 1, "shuffle": True}
    if compression == "lzf":
        return {"compression": "lzf", "shuffle": True}
    raise ValueError(f"compression must be gzip, lzf or None, got {compression!r}")


def write_events_h5(path: str | Path, events: Events, height: int, width: int, *,
                    compression: str | None = "gzip", t_offset_us: int | None = None,
                    attrs: dict[str, Any] | None = None) -> Path:
    """Write events in the DSEC layout, atomically: ``events/x`` uint16, ``events/y`` uint16,
    ``events/t`` int64 us relative to ``t_offset`` (int64 us; default: the first event's time, so
    epoch timestamps such as TUM's stay small), ``events/p`` uint8 (1 = positive),
    ``ms_to_idx`` uint64 (first event at or after each millisecond), root attributes ``height``,
    ``width`` and ``attrs``."""
    with EventStreamWriter(path, height, width, compression=compression, t_offset_us=t_offset_us,
                           attrs=attrs) as wr:
        wr.append(events)
    return Path(path)


class EventStreamWriter:
    """Append events chunk by chunk to a DSEC-layout HDF5 (for sequences too big for memory).
    Written to a temporary file and renamed on a clean ``close()``; an exception leaves nothing."""

    def __init__(self, path: str | Path, height: int, width: int, *, compression: str | None = "gzip",
                 t_offset_us: int | None = None, attrs: dict[str, Any] | None = None,
                 chunk: int = 1 << 18):
        import h5py

        self.path = Path(path)
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_path(self.path))
        self.f = h5py.File(tmp, "w")
        kw = _h5_kwargs(compression)
        g = self.f.create_group("events")
        self.ds = {k: g.create_dataset(k, shape=(0,), maxshape=(None,), dtype=dt, chunks=(chunk,), **kw)
                   for k, dt in (("x", np.uint16), ("y", np.uint16), ("t", np.int64), ("p", np.uint8))}
        self.f.attrs["height"] = int(height)
        self.f.attrs["width"] = int(width)
        for k, v in (attrs or {}).items():
            self.f.attrs[k] = v
        self.t_offset = None if t_offset_us is None else int(t_offset_us)
        self.n = 0
        self.last_t = None
        self._ms: list[np.ndarray] = []
        self._next_ms = 0

    def append(self, ev: Events) -> None:
        m = len(ev)
        if m == 0:
            return
        t_us = np.rint(ev.t * 1e6).astype(np.int64)
        if self.t_offset is None:
            self.t_offset = int(t_us[0])
        t_rel = t_us - self.t_offset
        if (self.last_t is not None and t_rel[0] < self.last_t) or np.any(np.diff(t_rel) < 0):
            raise DataError(f"{self.path}: events appended out of time order")
        if t_rel[0] < 0:
            raise DataError(f"{self.path}: event before t_offset")
        for k, v in (("x", ev.x), ("y", ev.y), ("t", t_rel), ("p", (ev.p > 0).astype(np.uint8))):
            d = self.ds[k]
            d.resize((self.n + m,))
            d[self.n:] = v
        last_ms = int(t_rel[-1] // 1000)
        if last_ms >= self._next_ms:
            ms = np.arange(self._next_ms, last_ms + 1, dtype=np.int64) * 1000
            self._ms.append(self.n + np.searchsorted(t_rel, ms, side="left"))
            self._next_ms = last_ms + 1
        self.n += m
        self.last_t = int(t_rel[-1])

    def close(self) -> None:
        tail = np.array([self.n], dtype=np.int64)  # the millisecond after the last event
        ms = np.concatenate(self._ms + [tail]) if self._ms else tail
        self.f.create_dataset("ms_to_idx", data=ms.astype(np.uint64))
        self.f.create_dataset("t_offset", data=np.int64(self.t_offset or 0))
        self.f.close()
        self._stack.close()

    def abort(self) -> None:
        with contextlib.suppress(Exception):
            self.f.close()
        self._stack.__exit__(RuntimeError, RuntimeError("aborted"), None)

    def __enter__(self) -> EventStreamWriter:
        return self

    def __exit__(self, et, e, tb) -> None:
        if et is None:
            self.close()
        else:
            self.abort()


def write_events_npz(path: str | Path, events: Events) -> Path:
    """Arrays x, y (uint16), t (float64 s), p (int8 +-1), atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, x=events.x, y=events.y, t=events.t, p=events.p)
    return Path(path)


# --------------------------------------------------------------------------- event images (HDF5)


class EventImageWriter:
    """Writes ``event_images.h5`` frame by frame: ``counts`` (N, 2, H, W) int32, chunk per frame,
    compressed; ``timestamps`` (N,) float64; ``attrs``. Atomic like :class:`EventStreamWriter`."""

    def __init__(self, path: str | Path, timestamps: np.ndarray, height: int, width: int, *,
                 attrs: dict[str, Any] | None = None, compression: str | None = "gzip"):
        import h5py

        self.path = Path(path)
        ts = np.asarray(timestamps, dtype=np.float64)
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_path(self.path))
        self.f = h5py.File(tmp, "w")
        self.counts = self.f.create_dataset("counts", shape=(len(ts), 2, height, width), dtype=np.int32,
                                            chunks=(1, 2, height, width), **_h5_kwargs(compression))
        self.f.create_dataset("timestamps", data=ts)
        self.f.attrs["height"] = int(height)
        self.f.attrs["width"] = int(width)
        self.f.attrs["layout"] = "counts[i] = events in (t[i-1], t[i]], channels [neg, pos]; counts[0] = 0"
        for k, v in (attrs or {}).items():
            self.f.attrs[k] = v

    def write(self, i: int, counts: np.ndarray) -> None:
        self.counts[i] = np.asarray(counts, dtype=np.int32)

    def close(self) -> None:
        self.f.close()
        self._stack.close()

    def __enter__(self) -> EventImageWriter:
        return self

    def __exit__(self, et, e, tb) -> None:
        if et is None:
            self.close()
        else:
            with contextlib.suppress(Exception):
                self.f.close()
            self._stack.__exit__(et, e, tb)


def write_event_images_h5(path: str | Path, counts: np.ndarray, timestamps: np.ndarray,
                          attrs: dict[str, Any] | None = None) -> Path:
    c = np.asarray(counts)
    with EventImageWriter(path, timestamps, c.shape[2], c.shape[3], attrs=attrs) as wr:
        for i in range(len(c)):
            wr.write(i, c[i])
    return Path(path)


class EventImages:
    """Reader of ``event_images.h5``: ``len()``, ``[i] -> (2, H, W) int32``, ``timestamps``,
    ``attrs``, ``height``, ``width``. Opens the file lazily (safe to pickle before first use)."""

    def __init__(self, path: str | Path):
        import h5py

        self.path = Path(path)
        if not self.path.is_file():
            raise DataError(f"{self.path}: event image file is missing")
        try:
            with h5py.File(self.path, "r") as f:
                if "counts" not in f:
                    raise DataError(f"{self.path}: no dataset 'counts' (expected (N, 2, H, W) event images)")
                shp = f["counts"].shape
                if len(shp) != 4 or shp[1] != 2:
                    raise DataError(f"{self.path}: counts has shape {shp}, expected (N, 2, H, W)")
                self.timestamps = np.asarray(f["timestamps"][()]) if "timestamps" in f else None
                self.attrs = {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}
        except OSError as e:
            raise DataError(f"{self.path}: cannot open HDF5 (truncated or not HDF5: "
                            f"{str(e).splitlines()[0]})") from None
        self.n, _, self.height, self.width = (int(s) for s in shp)
        self._f = None

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> np.ndarray:
        import h5py

        if self._f is None:
            self._f = h5py.File(self.path, "r")
        try:
            return np.asarray(self._f["counts"][i], dtype=np.int32)
        except OSError as e:
            raise DataError(f"{self.path}: cannot read counts[{i}] ({str(e).splitlines()[0]})") from None

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_f"] = None
        return d


# --------------------------------------------------------------------------- authors' PNGs

PNG_RE = re.compile(r"^(?P<scene>.*)_frame(?P<a>\d{6})_(?P<b>\d{6})\.png$")


def event_png_name(scene: str, i: int) -> str:
    """Name of the PNG with the events between frames i and i + 1."""
    return f"{scene}_frame{i:06d}_{i + 1:06d}.png"


def write_event_png(path: str | Path, counts: np.ndarray) -> None:
    """(2, H, W) [neg, pos] -> PNG with B = pos, G = neg, R = 0 (uint8, values above 255 clipped),
    uncompressed like the authors' files; atomic."""
    import cv2

    c = np.clip(np.asarray(counts), 0, 255).astype(np.uint8)
    arr = np.stack([c[1], c[0], np.zeros_like(c[0])], axis=-1)  # written as BGR
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), arr, [cv2.IMWRITE_PNG_COMPRESSION, 0]):
            raise DataError(f"{path}: cannot write PNG")


def read_event_png(path: str | Path) -> np.ndarray:
    """The loader's reading: cv2 BGR -> RGB [0, neg, pos] -> channels [1:] -> (2, H, W) int32."""
    from ..data.io import read_rgb

    rgb = read_rgb(path)
    return np.ascontiguousarray(rgb[..., 1:].transpose(2, 0, 1)).astype(np.int32)


def write_event_pngs(folder: str | Path, scene: str, counts: Iterable[np.ndarray]) -> list[Path]:
    """counts[i] (events of frame i, [0] = zeros) -> N - 1 files, file i = counts[i + 1]."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i, c in enumerate(counts):
        if i == 0:
            continue
        p = folder / event_png_name(scene, i - 1)
        write_event_png(p, c)
        out.append(p)
    return out


def list_event_pngs(folder: str | Path) -> list[Path]:
    """``*frame*.png`` in ``folder``, sorted by name (= time order), as the authors' loader does."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: event PNG folder is missing")
    return sorted(p for p in folder.glob("*frame*.png"))


# --------------------------------------------------------------------------- attach to a dataset


def _sum_raw(get: Callable[[int], np.ndarray], a: int, b: int, shape: tuple[int, int]) -> np.ndarray:
    """Sum of raw event images a+1..b (events of the raw frames after a up to b)."""
    out = np.zeros((2, *shape), np.int32)
    for k in range(a + 1, b + 1):
        out += get(k)
    return out


def attach_events(dataset: Any, path: str | Path | None = None) -> Any:
    """Give ``dataset`` an ``event_source(i) -> (2, h, w)`` for its frames and return it.

    ``path``: an ``event_images.h5``, a folder of the authors' PNGs, or a raw event file
    (integrated over (t_{i-1}, t_i] between the dataset's timestamps); default
    ``dataset.root / "events" / "event_images.h5"``.

    Frames and events are matched by time, never by position: an ``event_images.h5`` with
    timestamps is looked up by each frame's timestamp (a frame without an event image within
    1 ms is an error), so frames the dataset drops (TUM's association, start/stride) get the
    sum over every event image since the previous kept frame. PNGs carry no time and follow the
    dataset's ``frame_ids`` (positions in its raw frame list). Frame 0 gets zeros.

    Event images at the sensor's raw size go through the frames' own preparation
    (``Dataset.prepare_events``: undistortion, crop, area *mean* to the frame grid, so that a
    value stays a count per sensor pixel whatever ``camera.resize``); images that
    ``evennicer events`` simulated on the prepared frames (``frame_grid = "prepared"`` in the
    file) are used as they are."""
    root = getattr(dataset, "root", None)
    default = path is None
    if path is None:
        if root is None:
            raise DataError("attach_events: dataset has no root folder; pass the event path")
        path = Path(root) / "events" / "event_images.h5"
    path = Path(path)
    if not path.exists():
        if default:
            raise DataError(f"{path}: no event images; simulate them with `evennicer events {root}` "
                            "(or set data.events_path to a recording's events)")
        raise DataError(f"{path}: data.events_path does not exist (expected an event_images.h5, a "
                        "folder of event PNGs or a raw event file)")
    raw = dataset.raw_camera
    raw_hw = (int(raw.height), int(raw.width))
    out_hw = (int(dataset.camera.height), int(dataset.camera.width))
    n = len(dataset)
    ts = np.asarray(dataset.timestamps, dtype=np.float64)
    src_hw = raw_hw
    prepared = False

    if path.is_dir():
        files = list_event_pngs(path)
        raw_ids = _frame_ids(dataset)
        need = int(raw_ids.max()) if n else 0
        if len(files) < need:
            raise DataError(f"{path}: {len(files)} event PNGs, expected at least {need} "
                            "(one per frame pair)")

        def get_raw(k: int) -> np.ndarray:
            return read_event_png(files[k - 1])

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
        ev = read_events(path, height=raw_hw[0], width=raw_hw[1])
        raw_source = "raw"
        dataset.event_info = {"path": path, "kind": "raw", "t": ev.t}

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
            c = integrate(ev.x, ev.y, ev.t, ev.p, ts[i - 1], ts[i], raw_hw[0], raw_hw[1], right=True)
        else:
            c = _sum_raw(get_raw, int(raw_ids[i - 1]), int(raw_ids[i]), src_hw)
        return prepare(c)

    dataset.event_source = source
    if raw_source != "raw":
        dataset.event_info = {"path": path, "kind": raw_source}
    return dataset


def check_event_source(dataset: Any, sample: int = 8) -> list[str]:
    """Before a run: the events attached by :func:`attach_events` cover the frames' time span
    (raw recordings: at least 90 % of it) and are not far too few (on average at least
    max(1, 1e-4 x pixels) events per frame interval; stored images: over a sample of frames).
    Raises DataError naming the event file; returns lines worth logging."""
    info = getattr(dataset, "event_info", None)
    n = len(dataset)
    if info is None or n < 2:
        return []
    path = info["path"]
    ts = np.asarray(dataset.timestamps, dtype=np.float64)
    raw = dataset.raw_camera
    need = max(1.0, 1e-4 * raw.height * raw.width)
    if info["kind"] == "raw":
        t = info["t"]
        t0, t1 = float(ts[0]), float(ts[-1])
        e0, e1 = (float(t[0]), float(t[-1])) if len(t) else (np.nan, np.nan)
        span = t1 - t0
        cover = (min(e1, t1) - max(e0, t0)) / span if span > 0 else 1.0
        if not cover >= 0.9:
            raise DataError(f"{path}: events span {e0:.6f}-{e1:.6f} s, the frames {t0:.6f}-{t1:.6f} s "
                            f"({max(cover, 0.0):.0%} covered); expected events over the frames' time "
                            "span (the same clock, in seconds)")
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
    return [f"events checked: {path} ({per:.3g} {what})"]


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
