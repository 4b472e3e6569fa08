"""Checks of a dataset and its event source before a run starts, so that a bad frame 7 is an
error before any work, not after 7 frames of it. Each problem is a one-line :class:`DataError`
naming the file and what was expected.

The check is fast on long sequences: every frame's colour and depth files must exist, their
headers (size, bit depth) must match the camera and they must end with their format's end
marker (a JPEG cut short has no end-of-image marker, a PNG no IEND chunk); a sample of
:data:`SAMPLE` frames spread over the sequence (the first and last included) is decoded in full
and their depths must lie in a plausible range for ``camera.png_depth_scale``. A frame outside the
sample that is complete but corrupt inside is still reported when the run reads it (the run then
ends as ``failed`` with the reason in ``summary.json``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError
from .frame import Dataset

SAMPLE = 8
DEPTH_RANGE = (0.05, 50.0)  # metres: a plausible median of the valid depths of a frame
DEPTH_MODES = ("I;16", "I;16B", "I;16L", "I;16N", "I", "F")


def sample_indices(n: int, k: int | None = None) -> list[int]:
    k = SAMPLE if k is None else k
    if n <= 0:
        return []
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, min(n, k))})


def _open_header(path: Path, what: str):
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise DataError(f"{path}: {what} file is missing")
    try:
        with Image.open(path) as im:
            return im.size, im.mode
    except (UnidentifiedImageError, OSError) as e:
        raise DataError(f"{path}: cannot decode {what} ({e}); expected a "
                        f"{'16-bit PNG' if what == 'depth' else 'JPEG or PNG'}") from None


JPEG_SOI, JPEG_EOI = b"\xff\xd8", b"\xff\xd9"
PNG_SIG = b"\x89PNG\r\n\x1a\n"


def _check_complete(path: Path, what: str) -> None:
    """A JPEG must hold its end-of-image marker and a PNG its IEND chunk within the file's last
    64 bytes (writers may pad after them); a file cut short has neither."""
    with open(path, "rb") as f:
        head = f.read(8)
        f.seek(0, 2)
        f.seek(max(0, f.tell() - 64))
        tail = f.read()
    if head.startswith(JPEG_SOI) and JPEG_EOI not in tail:
        raise DataError(f"{path}: {what} is truncated (the JPEG has no end-of-image marker); "
                        "expected a complete file")
    if head.startswith(PNG_SIG) and b"IEND" not in tail:
        raise DataError(f"{path}: {what} is truncated (the PNG has no IEND chunk); expected a "
                        "complete file")


def _decode_fully(path: Path, what: str) -> None:
    from PIL import Image, ImageFile

    old = ImageFile.LOAD_TRUNCATED_IMAGES
    ImageFile.LOAD_TRUNCATED_IMAGES = False
    try:
        with Image.open(path) as im:
            im.load()
    except OSError as e:
        raise DataError(f"{path}: {what} is truncated or corrupt ({e})") from None
    finally:
        ImageFile.LOAD_TRUNCATED_IMAGES = old


def validate_dataset(ds: Dataset) -> list[str]:
    """Check ``ds`` (its ``frame_files``; none for an in-memory reader) before a run. Raises
    DataError; returns the lines worth logging (what was checked, what the reader changed)."""
    from .io import read_depth_png

    notes = list(ds.notes)
    n = len(ds)
    if n == 0:
        raise DataError(f"{ds.root or ds.name}: no frames to process (check data.start, "
                        "data.num_frames)")
    if ds.frame_files(0) is None:
        return notes
    files = ds.frame_files
    cam = ds.raw_camera
    want = (int(cam.width), int(cam.height))
    step = int(ds.rgbd_step)  # rpg_event_dense: RGB-D on every step-th frame
    rgbd = list(range(0, n, step))
    for i in rgbd:
        cpath, dpath = (Path(p) for p in files(i))
        size, _ = _open_header(cpath, "image")
        if size != want:
            raise DataError(f"{cpath}: image is {size[0]}x{size[1]}, the camera config says "
                            f"{want[0]}x{want[1]} (camera.width, camera.height)")
        _check_complete(cpath, "image")
        dsize, mode = _open_header(dpath, "depth")
        _check_complete(dpath, "depth")
        if mode not in DEPTH_MODES:
            bits = "8-bit" if mode in ("L", "P", "1", "LA") else f"mode {mode}"
            raise DataError(f"{dpath}: depth PNG is {bits}, expected a single-channel 16-bit PNG "
                            "(value = metres x camera.png_depth_scale)")
        if dsize != size:
            raise DataError(f"{dpath}: depth is {dsize[0]}x{dsize[1]} but its image {cpath.name} is "
                            f"{size[0]}x{size[1]}; expected the same size")
    scale = float(getattr(ds, "depth_scale", 1.0))
    meds = []
    sample = [rgbd[k] for k in sample_indices(len(rgbd))]
    for i in sample:
        cpath, dpath = (Path(p) for p in files(i))
        _decode_fully(cpath, "image")
        _decode_fully(dpath, "depth")
        d = read_depth_png(dpath, scale)
        valid = d[d > 0]
        if valid.size:
            meds.append((float(np.median(valid)), dpath))
    if not meds:
        raise DataError(f"{Path(files(0)[1]).parent}: no valid depth (all zero) in the "
                        f"{len(sample)} frames checked")
    lo, hi = DEPTH_RANGE
    for med, dpath in meds:
        if not lo <= med <= hi:
            raise DataError(f"{dpath}: median depth {med:.3g} m at camera.png_depth_scale={scale:g}, "
                            f"expected {lo:g}-{hi:g} m (is camera.png_depth_scale right? Replica "
                            "6553.5, TUM 5000, RPG 1000)")
    notes.append(f"dataset checked: {len(rgbd)} frames' files and headers, {len(sample)} frames "
                 "decoded in full")
    return notes
