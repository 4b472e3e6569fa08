"""Event images: window integration, down-sampling (area sum / mean, NEAREST) and Gaussian blur.

Event images are (2, H, W) int32 counts, channel 0 = negative, 1 = positive. The low-resolution
pixel grid is the one of :meth:`PinholeCamera.pixel_grid`: output pixel i covers the input span
[i * H / h, (i + 1) * H / h). Blur reproduces torchvision's ``gaussian_blur`` (kernel formula,
default sigma, reflect padding, rounding back for integer inputs) with plain ``torch`` ops.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch
import torch.nn.functional as F

# RGB -> gray weights (OpenCV's RGB2GRAY, as esim_py reads its images): the simulator's log
# intensity, the analytic event model and the sparse event loss all use these.
GRAY_WEIGHTS = (0.299, 0.587, 0.114)

# --------------------------------------------------------------------------- integration


def _bounds(t: np.ndarray, t0, t1, right: bool) -> tuple[np.ndarray, np.ndarray]:
    side = "right" if right else "left"
    return np.searchsorted(t, t0, side=side), np.searchsorted(t, t1, side=side)


def count_image(x: np.ndarray, y: np.ndarray, p: np.ndarray, height: int, width: int) -> np.ndarray:
    """Events -> (2, H, W) int32 counts [neg, pos]; positive = p > 0 (so 0/1 and -1/+1
    polarities both work). One bincount."""
    n = height * width
    idx = ((np.asarray(p) > 0).astype(np.int64) * n + np.asarray(y, np.int64) * width
           + np.asarray(x, np.int64))
    return np.bincount(idx, minlength=2 * n).astype(np.int32).reshape(2, height, width)


def integrate(x: np.ndarray, y: np.ndarray, t: np.ndarray, p: np.ndarray, t0: float, t1: float,
              height: int, width: int, *, right: bool = False) -> np.ndarray:
    """Events with t in [t0, t1) -> (2, H, W) int32 [neg, pos] (``right=True``: (t0, t1]).

    ``t`` (N,) must be sorted; positive = p > 0. Binary search for the window, then
    :func:`count_image`."""
    i0, i1 = _bounds(t, t0, t1, right)
    i0, i1 = int(i0), int(i1)
    if i1 <= i0:
        return np.zeros((2, height, width), np.int32)
    return count_image(x[i0:i1], y[i0:i1], p[i0:i1], height, width)


def integrate_windows(x: np.ndarray, y: np.ndarray, t: np.ndarray, p: np.ndarray, edges: np.ndarray,
                      height: int, width: int, *, right: bool = False) -> np.ndarray:
    """Many consecutive windows [edges[k], edges[k+1]) (``right``: (edges[k], edges[k+1]]) ->
    (K, 2, H, W) int32, K = len(edges) - 1, in one bincount. ``t`` and ``edges`` sorted."""
    edges = np.asarray(edges, dtype=np.float64)
    k = len(edges) - 1
    n = height * width
    if k <= 0:
        return np.zeros((0, 2, height, width), np.int32)
    i0, i1 = _bounds(t, edges[0], edges[-1], right)
    tt = np.asarray(t[i0:i1])
    win = np.searchsorted(edges, tt, side="left" if right else "right") - 1
    win = np.clip(win, 0, k - 1)
    idx = (win.astype(np.int64) * (2 * n) + (np.asarray(p[i0:i1]) > 0).astype(np.int64) * n
           + np.asarray(y[i0:i1], np.int64) * width + np.asarray(x[i0:i1], np.int64))
    return np.bincount(idx, minlength=k * 2 * n).astype(np.int32).reshape(k, 2, height, width)


# --------------------------------------------------------------------------- down-sampling


@lru_cache(maxsize=64)
def _area_matrix(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) float64: overlap of output span [i*n_in/n_out, (i+1)*n_in/n_out) with input
    pixel [j, j+1). Every column sums to 1 (each input pixel is shared out whole)."""
    edges = np.arange(n_out + 1, dtype=np.float64) * n_in / n_out
    lo, hi = edges[:-1, None], edges[1:, None]
    j = np.arange(n_in, dtype=np.float64)[None, :]
    return np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None)


def _is_int_dtype(x) -> bool:
    if isinstance(x, torch.Tensor):
        return not (x.is_floating_point() or x.is_complex())
    return np.issubdtype(np.asarray(x).dtype, np.integer)


def _resample(x, h: int, w: int, normalise: bool):
    is_t = isinstance(x, torch.Tensor)
    H, W = int(x.shape[-2]), int(x.shape[-1])
    if (H, W) == (h, w):
        return x.clone() if is_t else np.array(x)
    if H % h == 0 and W % w == 0 and not normalise and _is_int_dtype(x):
        fy, fx = H // h, W // w
        shp = tuple(x.shape[:-2]) + (h, fy, w, fx)
        if is_t:
            return x.reshape(shp).sum(dim=(-3, -1), dtype=x.dtype)
        a = np.asarray(x)
        return a.reshape(shp).sum(axis=(-3, -1), dtype=a.dtype)
    ay, ax = _area_matrix(H, h), _area_matrix(W, w)
    if normalise:
        ay = ay / ay.sum(1, keepdims=True)
        ax = ax / ax.sum(1, keepdims=True)
    if is_t:
        dt = x.dtype if x.is_floating_point() else torch.float64
        Ay = torch.as_tensor(ay, dtype=dt, device=x.device)
        Ax = torch.as_tensor(ax, dtype=dt, device=x.device)
        out = Ay @ x.to(dt) @ Ax.T
        return out.to(torch.float32) if not x.is_floating_point() else out
    a = np.asarray(x)
    af = a.astype(np.float64)
    out = ay @ af @ ax.T
    return out.astype(a.dtype if np.issubdtype(a.dtype, np.floating) else np.float32)


def area_sum(counts, h: int, w: int):
    """(..., H, W) -> (..., h, w) sums over each output pixel's span [i*H/h, (i+1)*H/h).

    Integer factors with integer input: exact integer sums (same dtype). Otherwise fractional
    area weights (an input pixel split between two outputs is shared in proportion), float32 for
    integer input; the total is preserved. numpy arrays and torch tensors alike."""
    return _resample(counts, h, w, normalise=False)


def area_mean(img, h: int, w: int):
    """(..., H, W) -> (..., h, w) area average with the weights of :func:`area_sum`, normalised.
    Images are channel-first here: (3, H, W) or (B, 3, H, W)."""
    return _resample(img, h, w, normalise=True)


def centre_indices(n_in: int, n_out: int) -> np.ndarray:
    """The input index nearest to each output pixel centre (i + 0.5) n_in / n_out - 0.5 (the
    grid of ``PinholeCamera.pixel_grid``, where a low-resolution render casts its rays; ties
    round half to even, as ``np.rint``), clipped."""
    c = (np.arange(n_out, dtype=np.float64) + 0.5) * (n_in / n_out) - 0.5
    return np.clip(np.rint(c).astype(np.int64), 0, n_in - 1)


def nearest_downsample(x, h: int, w: int):
    """(..., H, W) -> (..., h, w) point sampling at the full-resolution pixel nearest to each
    low-resolution pixel centre (:func:`centre_indices`): the original's NEAREST keeps one
    pixel in (H W)/(h w) the same way (the faithful mode; discards most events), but on the
    rays' grid, where torchvision's floor(i H / h) lies half a low-resolution pixel off."""
    H, W = int(x.shape[-2]), int(x.shape[-1])
    iy, ix = centre_indices(H, h), centre_indices(W, w)
    if isinstance(x, torch.Tensor):
        ty = torch.as_tensor(iy, device=x.device)
        tx = torch.as_tensor(ix, device=x.device)
        return x.index_select(-2, ty).index_select(-1, tx)
    a = np.asarray(x)
    return a[..., iy[:, None], ix[None, :]]


# --------------------------------------------------------------------------- Gaussian blur


def default_sigma(k: int) -> float:
    """torchvision's default: 0.3 * ((k - 1) / 2 - 1) + 0.8 (= 1.7 for k = 9)."""
    return 0.3 * ((k - 1) * 0.5 - 1) + 0.8


def gaussian_kernel(k: int, sigma: float | None = None, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(k, k) kernel of torchvision's formula: 1D pdf on linspace(-(k-1)/2, (k-1)/2, k),
    normalised, outer product."""
    if k < 1 or k % 2 == 0:
        raise ValueError(f"gaussian kernel size must be odd and positive, got {k}")
    s = default_sigma(k) if sigma is None else float(sigma)
    half = (k - 1) * 0.5
    xs = torch.linspace(-half, half, steps=k, dtype=dtype)
    pdf = torch.exp(-0.5 * (xs / s).pow(2))
    k1 = pdf / pdf.sum()
    return torch.mm(k1[:, None], k1[None, :])


def gaussian_blur(x: torch.Tensor, k: int, sigma: float | None = None) -> torch.Tensor:
    """Depthwise blur of (..., C, H, W) with reflect padding k // 2; differentiable.
    Integer input is computed in float32 and returned as float32 (see :func:`gaussian_blur_uint8`).
    An image no larger than the padding (reflect needs k // 2 < H and < W; e.g. a 15x15 kernel on
    a 7x9 event image of a tiny scene) is padded by edge replication instead."""
    if not isinstance(x, torch.Tensor):
        x = torch.as_tensor(np.asarray(x))
    if not x.is_floating_point():
        x = x.to(torch.float32)
    shp = x.shape
    if x.dim() < 3:
        raise ValueError(f"gaussian_blur: expected (..., C, H, W), got shape {tuple(shp)}")
    c = shp[-3]
    y = x.reshape(-1, c, shp[-2], shp[-1])
    ker = gaussian_kernel(k, sigma, dtype=x.dtype).to(x.device).expand(c, 1, k, k)
    p = k // 2
    y = F.pad(y, [p, p, p, p], mode="reflect" if p < min(shp[-2], shp[-1]) else "replicate")
    y = F.conv2d(y, ker, groups=c)
    return y.reshape(shp)


def gaussian_blur_uint8(x, k: int, sigma: float | None = None) -> torch.Tensor:
    """torchvision's behaviour on integer tensors: blur in float32, ``torch.round``, cast back to
    the input's integer dtype (uint8 in the original code). For the faithful event loss."""
    t = x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x))
    if t.is_floating_point():
        raise ValueError("gaussian_blur_uint8: expected an integer tensor")
    return torch.round(gaussian_blur(t.to(torch.float32), k, sigma)).to(t.dtype)
