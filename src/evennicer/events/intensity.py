"""Log intensity of RGB frames, as the simulator sees them: ``L = ln(gray + eps)``.

:func:`log_intensity` is the model's own (float gray, weights ``images.GRAY_WEIGHTS``);
:func:`esim_py_log_image` reproduces esim_py's preprocessing of 8-bit files (uint8 OpenCV gray).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .images import GRAY_WEIGHTS


def log_intensity(rgb: np.ndarray, eps: float = 1e-3) -> np.ndarray:
    """L = ln(gray + eps) -> float32 (...,), gray = 0.299 R + 0.587 G + 0.114 B on [0, 1].

    rgb: (..., 3) float in [0, 1] or uint8 (divided by 255 first). A (H, W) array is taken as
    gray already. Torch tensors are accepted (converted with ``.numpy()``)."""
    a = rgb.detach().cpu().numpy() if hasattr(rgb, "detach") else np.asarray(rgb)
    if a.ndim == 2 and a.dtype == np.uint8:  # 8-bit gray: a table of the 256 values (cv2.LUT:
        import cv2  # ~5x faster than numpy's fancy indexing, 2x faster than computing the log)

        return cv2.LUT(np.ascontiguousarray(a), _gray_log_table(float(eps)))
    if a.ndim == 3 and a.shape[-1] == 3 and a.dtype in (np.uint8, np.float32, np.float64):
        import cv2  # one SIMD pass; float RGB2GRAY uses exactly 0.299, 0.587, 0.114

        g = cv2.cvtColor(np.ascontiguousarray(a, dtype=np.float32), cv2.COLOR_RGB2GRAY)
        if a.dtype == np.uint8:
            g *= np.float32(1.0 / 255.0)
        g += np.float32(eps)
        return np.log(g, out=g)
    if a.dtype == np.uint8:
        a = a.astype(np.float32) * np.float32(1.0 / 255.0)
    else:
        a = a.astype(np.float32, copy=False)
    if a.ndim >= 3 and a.shape[-1] == 3:
        wr, wg, wb = (np.float32(c) for c in GRAY_WEIGHTS)
        gray = wr * a[..., 0] + wg * a[..., 1] + wb * a[..., 2]
    elif a.ndim == 2:
        gray = a
    else:
        raise ValueError(f"log_intensity: expected (..., 3) RGB or (H, W) gray, got shape {a.shape}")
    return np.log(gray + np.float32(eps)).astype(np.float32)


@lru_cache(maxsize=16)
def _gray_log_table(eps: float) -> np.ndarray:
    """ln(g / 255 + eps) for g = 0..255, computed as log_intensity computes it for any array."""
    g = np.arange(256, dtype=np.uint8).astype(np.float32) * np.float32(1.0 / 255.0)
    table = np.log(g + np.float32(eps)).astype(np.float32)
    table.flags.writeable = False
    return table


def esim_py_log_image(img: np.ndarray, eps: float = 1e-3, *, rgb: bool = False) -> np.ndarray:
    """esim_py's preprocessing of a decoded 8-bit image (BGR as cv2.imread gives it, or RGB with
    ``rgb=True``): cvtColor to gray with OpenCV's fixed-point rounding to uint8, /255 in float32,
    ln(+eps). -> (H, W) float32. Use it to reproduce the authors' GT from JPEG files exactly."""
    import cv2

    a = np.asarray(img)
    code = cv2.COLOR_RGB2GRAY if rgb else cv2.COLOR_BGR2GRAY
    gray = cv2.cvtColor(a, code) if a.ndim == 3 else a
    g = gray.astype(np.float32) * np.float32(1.0 / 255.0)
    return np.log(g + np.float32(eps)).astype(np.float32)
