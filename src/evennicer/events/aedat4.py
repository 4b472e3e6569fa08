"""AEDAT4 files (iniVation's DV software) read with ``aedat`` (a Rust decoder, packet by packet).

The first ``events`` stream of the file is read; its packets come as NumPy arrays (t in
microseconds, x, y, on), so :func:`iter_aedat4_events` holds one chunk of events at a time.
Errors are one-line :class:`DataError`\\ s naming the file.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import DataError
from .eventset import Events

AEDAT4_SUFFIXES = (".aedat4", ".aedat")


def is_aedat4(path: str | Path) -> bool:
    return Path(path).suffix.lower() in AEDAT4_SUFFIXES


def _decoder(p: Path):
    try:
        import aedat
    except ImportError:
        raise DataError(f"{p}: reading AEDAT4 needs the 'aedat' package (pip install aedat)") from None
    if not p.is_file():
        raise DataError(f"{p}: AEDAT4 file is missing")
    if p.stat().st_size == 0:
        raise DataError(f"{p}: AEDAT4 file is empty")
    try:
        return aedat.Decoder(p)
    except Exception as e:  # noqa: BLE001 - the Rust decoder raises plain exceptions of its own
        raise DataError(f"{p}: not a readable AEDAT4 file ({_first_line(e)})") from None


def _first_line(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    return s[0] if s else type(e).__name__


def aedat4_sensor(path: str | Path) -> tuple[int, int, int]:
    """(stream id, height, width) of the file's first events stream."""
    p = Path(path)
    streams = _decoder(p).id_to_stream()
    ids = sorted(k for k, v in streams.items() if v.get("type") == "events")
    if not ids:
        kinds = ", ".join(sorted({str(v.get("type")) for v in streams.values()})) or "none"
        raise DataError(f"{p}: no events stream (expected an AEDAT4 file with polarity events; "
                        f"its streams: {kinds})")
    s = streams[ids[0]]
    return ids[0], int(s["height"]), int(s["width"])


def iter_aedat4_events(path: str | Path, chunk: int = 1 << 20) -> Iterator[Events]:
    """Events of the first events stream in chunks of about ``chunk`` events (whole packets);
    t: seconds (the file's microseconds / 1e6), on -> +1, off -> -1."""
    p = Path(path)
    sid, h, w = aedat4_sensor(p)
    parts: list[np.ndarray] = []
    count = 0
    try:
        for packet in _decoder(p):
            if packet["stream_id"] != sid or "events" not in packet:
                continue
            ev = packet["events"]
            if len(ev):
                parts.append(ev)
                count += len(ev)
            if count >= chunk:
                yield _events(parts, h, w)
                parts, count = [], 0
    except DataError:
        raise
    except Exception as e:  # noqa: BLE001 - a truncated packet surfaces as the decoder's error
        raise DataError(f"{p}: cannot read AEDAT4 packets (corrupt or truncated? {_first_line(e)})") from None
    if parts:
        yield _events(parts, h, w)


def _events(parts: list[np.ndarray], h: int, w: int) -> Events:
    a = np.concatenate(parts)
    return Events(a["x"], a["y"], a["t"].astype(np.float64) * 1e-6, np.where(a["on"], 1, -1), h, w)
