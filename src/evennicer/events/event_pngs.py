"""The authors' PNG event images (reference section 9.2).

``<scene>_frame%06d_%06d.png`` for the pair (i, i+1), written with cv2 so the file's B = positive,
G = negative, R = 0, uint8 (counts above 255 are clipped, where the original wrapped); reading
gives (2, H, W) int32 [neg, pos]. N frames have N - 1 files; frame 0 gets zeros.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..runs import atomic_path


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
