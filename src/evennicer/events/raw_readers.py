"""Raw event files, read by format: :func:`read_events`.

ECD text (``t x y p`` per line, t in seconds, p 0/1), DSEC-layout HDF5 (``events/{x,y,t,p}`` with t
in microseconds relative to ``t_offset``, ``ms_to_idx``), NumPy ``.npz`` (arrays x, y, t, p) or
``.npy`` (a structured array with fields x, y, t, p, or an (N, 4) array with columns x, y, t, p).
In ``.npy``/``.npz`` a float ``t`` is seconds and an integer ``t`` is microseconds. Polarities 0/1
or -1/+1 become int8 -1/+1. Recordings: ROS 1 ``.bag`` and ROS 2 bags (a folder with
``metadata.yaml``, ``.mcap``, ``.db3``) with a ``dvs_msgs/EventArray`` topic (:mod:`.bags`), and
AEDAT4 (``.aedat4``, :mod:`.aedat4`); both give their sensor size and are read chunk by chunk.

Bad input raises a one-line :class:`DataError` naming the file: an empty file, negative or
non-finite timestamps, timestamps that decrease (``sort=True`` sorts them, stably, for callers of
:func:`read_events`), coordinates outside the sensor when its size is known (``clip=True`` drops
those events), negative or non-integer coordinates, polarities other than 0/1/-1, a truncated or
foreign HDF5.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError
from .eventset import Events

H5_SUFFIXES = (".h5", ".hdf5", ".hdf")


def is_recording(path: str | Path) -> bool:
    """A ROS bag (ROS 1 file, ROS 2 folder or storage file) or an AEDAT4 file, by its name."""
    from .aedat4 import is_aedat4
    from .bags import is_bag

    return is_bag(path) or is_aedat4(path)


def read_events(path: str | Path, *, height: int | None = None, width: int | None = None,
                sort: bool = False, clip: bool = False, topic: str | None = None) -> Events:
    """Read a raw event file (ECD text, DSEC HDF5, .npy, .npz, a ROS bag, AEDAT4) ->
    :class:`Events` (sorted by t).

    height/width: the sensor size, if known (an HDF5 written by us, a bag and an AEDAT4 file
    store it; given values win). ``sort``: sort unsorted timestamps instead of failing. ``clip``:
    drop events outside the sensor instead of failing. ``topic``: a bag's dvs_msgs/EventArray
    topic (default: its only one)."""
    p = Path(path)
    if is_recording(p):
        return _read_recording(p, height, width, sort, clip, topic)
    if topic is not None:
        raise DataError(f"{p}: data.events_topic is for ROS bags, this is not one (.bag, .mcap, "
                        ".db3 or a folder with metadata.yaml)")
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


def _read_recording(p: Path, height: int | None, width: int | None, sort: bool, clip: bool,
                    topic: str | None) -> Events:
    """A bag's or AEDAT4 file's events, checked chunk by chunk as they arrive (already typed:
    uint16 coordinates, +-1 polarities); at the peak the chunks and their concatenation are held
    (2 x 13 bytes per event), never a decoded message object per event."""
    from .aedat4 import is_aedat4, iter_aedat4_events
    from .bags import iter_bag_events

    if topic is not None and is_aedat4(p):
        raise DataError(f"{p}: an AEDAT4 file has no topics (data.events_topic is for ROS bags)")
    chunks = iter_aedat4_events(p) if is_aedat4(p) else iter_bag_events(p, topic)
    parts: list[Events] = []
    n = 0
    last: float | None = None
    unsorted = False
    h, w = height, width
    for ev in chunks:
        h = h if h is not None else ev.height
        w = w if w is not None else ev.width
        if h is not None and w is not None:
            out = (ev.x >= w) | (ev.y >= h)
            if out.any():
                k = int(np.argmax(out))
                if not clip:
                    raise DataError(f"{p}: event {n + k} at (x={int(ev.x[k])}, y={int(ev.y[k])}) lies "
                                    f"outside the {w}x{h} sensor (is camera.width/height the event "
                                    "sensor's size?)")
                ev = ev.take(~out)
        t = ev.t
        if not len(t):
            continue
        if not np.isfinite(t).all():
            raise DataError(f"{p}: event {n + int(np.argmin(np.isfinite(t)))} has a non-finite timestamp")
        if t.min() < 0:
            raise DataError(f"{p}: event {n + int(np.argmax(t < 0))} has a negative timestamp {t.min():g} s")
        inside = t[1:] >= t[:-1]
        if (last is not None and t[0] < last) or not inside.all():
            if not sort:
                k = 0 if last is not None and t[0] < last else int(np.argmin(inside)) + 1
                before = last if k == 0 else t[k - 1]
                raise DataError(f"{p}: timestamps decrease at event {n + k} ({t[k]:.9g} s after "
                                f"{before:.9g} s); expected events sorted by time")
            unsorted = True
        last = max(float(t.max()), last) if last is not None else float(t.max())
        parts.append(ev)
        n += len(ev)
    if n == 0:
        raise DataError(f"{p}: no events" + (f" inside the {w}x{h} sensor" if clip else ""))
    ev = Events.concat(parts, h, w)
    del parts
    if unsorted:
        ev = ev.take(np.argsort(ev.t, kind="stable"))
    return ev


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
