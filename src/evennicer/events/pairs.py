"""The authors' per-pair event images: each consecutive frame pair simulated on its own.

:func:`pair_counts` reproduces esim.cpp's float32 running sum ``cross += C``, so its counts equal
a port of esim.cpp bit for bit (given the same float32 L); the plain closed form
``floor(dL / C)`` (``exact=False``) differs from it only where dL/C is within float32 rounding of
an integer. :func:`esim_py_pair` ports the whole esim_py call, including a quirk found while
porting: ``init`` shares one buffer between ``last_img_`` and ``ref_values_`` (a shallow cv::Mat
copy), so within the first interval after (re-)initialisation every crossing moves the "previous
image" value too. Event times then bunch up (t_k = t0 + C*dt / (L1 - L_{k-1})) and the refractory
period *does* drop events of pixels with |dL| >~ 1.0 at dt = 1/120 s. That quirk is opt-in
(``alias=True``); the default per-pair mode is the closed form (the reference spec, section 9.3).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .esim import TOLERANCE
from .eventset import Events
from .intensity import log_intensity


@nb.njit(cache=True)
def _pair_counts_f32(L0, L1, c_pos, c_neg, out):  # pragma: no cover - numba
    """esim.cpp's crossing loop (float32 running sum), counts only, no refractory."""
    n = L0.shape[0]
    cp = np.float32(c_pos)
    cn = np.float32(c_neg)
    for i in range(n):
        it = L0[i]
        itdt = L1[i]
        if abs(np.float64(it) - np.float64(itdt)) > TOLERANCE:
            cross = it
            k = 0
            if itdt >= it:
                while True:
                    cross = np.float32(cross + cp)
                    if cross > it and cross <= itdt:
                        k += 1
                    else:
                        break
                out[1, i] = k
            else:
                while True:
                    cross = np.float32(cross - cn)
                    if cross < it and cross >= itdt:
                        k += 1
                    else:
                        break
                out[0, i] = k


def pair_counts(img0: np.ndarray, img1: np.ndarray, c_pos: float = 0.1, c_neg: float = 0.1,
                eps: float = 1e-3, *, exact: bool = True, is_log: bool = False) -> np.ndarray:
    """The authors' per-pair event image: (2, H, W) int32 [neg, pos] = floor(relu(-+dL) / C).

    img0, img1: (H, W, 3) RGB (uint8 or float [0, 1]), or log intensities (H, W) when
    ``is_log``. ``exact=True`` counts with esim.cpp's float32 running sum (the reference is
    re-initialised to L0 for the pair, as the authors' script does), so it equals a port of
    esim.cpp; ``exact=False`` is the float64 closed form, which can differ by one where dL / C is
    within float32 rounding of an integer. The refractory period never binds here (section 9.3);
    see :func:`esim_py_pair` for esim_py's buffer-sharing quirk."""
    L0 = np.asarray(img0, dtype=np.float32) if is_log else log_intensity(img0, eps)
    L1 = np.asarray(img1, dtype=np.float32) if is_log else log_intensity(img1, eps)
    if L0.shape != L1.shape:
        raise ValueError(f"pair_counts: image shapes differ {L0.shape} vs {L1.shape}")
    h, w = L0.shape
    if exact:
        out = np.zeros((2, h * w), dtype=np.int32)
        _pair_counts_f32(np.ascontiguousarray(L0).ravel(), np.ascontiguousarray(L1).ravel(),
                         float(c_pos), float(c_neg), out)
        return out.reshape(2, h, w)
    d = L1.astype(np.float64) - L0.astype(np.float64)
    d = np.where(np.abs(d) > TOLERANCE, d, 0.0)
    pos = np.floor(np.maximum(d, 0.0) / c_pos)
    neg = np.floor(np.maximum(-d, 0.0) / c_neg)
    return np.stack([neg, pos]).astype(np.int32)


@nb.njit(cache=True)
def _esim_py_pair_kernel(L0, L1, c_pos, c_neg, refractory, t0, t1, alias,
                         out_x, out_t, out_p):  # pragma: no cover - numba
    """Literal port of esim_py's imageCallback for the first interval after init."""
    n = L0.shape[0]
    dt = t1 - t0
    cp = np.float32(c_pos)
    cn = np.float32(c_neg)
    m = 0
    for i in range(n):
        itdt = L1[i]
        it = L0[i]
        prev = L0[i]
        last = 0.0
        if abs(np.float64(it) - np.float64(itdt)) > TOLERANCE:
            pos = itdt >= it
            C = cp if pos else cn
            pol = np.float32(1.0) if pos else np.float32(-1.0)
            cross = prev
            while True:
                cross = np.float32(cross + pol * C)
                if (pos and cross > it and cross <= itdt) or ((not pos) and cross < it and cross >= itdt):
                    edt = np.float64(np.float32(cross - it)) * dt / np.float64(np.float32(itdt - it))
                    t = t0 + edt
                    if last == 0.0 or t - last >= refractory:
                        out_x[m] = i
                        out_t[m] = t
                        out_p[m] = 1 if pos else -1
                        m += 1
                        last = t
                    prev = cross
                    if alias:
                        it = cross
                else:
                    break
    return m


def esim_py_pair(L0: np.ndarray, L1: np.ndarray, c_pos: float = 0.1, c_neg: float = 0.1,
                 refractory: float = 1e-4, t0: float = 0.0, t1: float = 1.0 / 120.0,
                 alias: bool = True) -> Events:
    """esim_py's ``generateFromStampedImageSequence([img0, img1], [t0, t1])`` on float32 log
    images L0, L1 (H, W): the literal crossing loop, refractory and ``last == 0`` test included.
    ``alias=True`` reproduces the shared buffer of ``last_img_`` and ``ref_values_`` after init
    (see the module docstring); ``alias=False`` is the loop as its authors meant it. Events are
    sorted by time (stable)."""
    L0 = np.ascontiguousarray(L0, dtype=np.float32)
    L1 = np.ascontiguousarray(L1, dtype=np.float32)
    h, w = L0.shape
    a, b = L0.ravel(), L1.ravel()
    d = np.abs(b.astype(np.float64) - a.astype(np.float64))
    cap = int(np.sum(np.floor(d / min(c_pos, c_neg)) + 2))
    xs = np.empty(cap, dtype=np.int64)
    ts = np.empty(cap, dtype=np.float64)
    ps = np.empty(cap, dtype=np.int8)
    m = _esim_py_pair_kernel(a, b, float(c_pos), float(c_neg), float(refractory), float(t0),
                             float(t1), bool(alias), xs, ts, ps)
    idx = xs[:m]
    order = np.argsort(ts[:m], kind="stable")
    return Events((idx % w)[order], (idx // w)[order], ts[:m][order], ps[:m][order], h, w)
