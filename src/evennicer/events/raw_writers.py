"""Raw event files, written atomically: DSEC-layout HDF5 (:func:`write_events_h5`, chunk by chunk
with :class:`EventStreamWriter`) and ``.npz`` (:func:`write_events_npz`).
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from ..runs import atomic_path
from .eventset import Events


def h5_compression(compression: str | None) -> dict:
    """h5py ``create_dataset`` keywords for ``compression``: gzip (level 1) or lzf, both with the
    shuffle filter; None: no compression."""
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
        kw = h5_compression(compression)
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
