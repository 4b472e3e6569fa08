"""Stored event images, ``event_images.h5``: :class:`EventImageWriter`, :func:`write_event_images_h5`
and the reader :class:`EventImages`.

Dataset ``counts`` (N, 2, H, W) int32 (entry i = events in (t_{i-1}, t_i], entry 0 = zeros),
dataset ``timestamps`` (N,) float64 s, attributes ``c_pos``, ``c_neg``, ``mode``, ``sampling`` and
the other simulator settings.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from ..runs import atomic_path
from .raw_writers import h5_compression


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
                                            chunks=(1, 2, height, width), **h5_compression(compression))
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
