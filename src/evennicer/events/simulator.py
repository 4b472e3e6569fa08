"""ESIM-style event camera simulator: stream mode (ESIM model) and the authors' per-pair mode.

Model (ESIM, Rebecq et al. 2018; ``esim_py`` of rpg_vid2e):

* log intensity ``L = ln(gray + eps)``, gray = 0.299 R + 0.587 G + 0.114 B on [0, 1] values;
* a per-pixel reference level, set from the first sample (which emits nothing);
* L is linear in time between consecutive samples; every crossing of ``ref + C+`` (or
  ``ref - C-``) emits one event at its own interpolated time and moves the reference by one C;
* a crossing within ``refractory`` seconds of the pixel's previous *emitted* event is dropped,
  while the reference still moves;
* the events of each :meth:`EventSimulator.step` are sorted by time (stable: ties keep pixel order).

Polarity convention in memory: ``p`` is int8 +1 (brighter) / -1 (darker). Readers map 0/1 files to
-1/+1. Timestamps are float64 seconds. Coordinates are uint16 (column ``x``, row ``y``).

Numerics. The stream simulator keeps the reference in float64 and places the k-th level at
``ref + k*C`` (a product, no running sum), so it does not drift. The per-pair mode
(:func:`pair_counts`) instead reproduces esim.cpp's float32 running sum ``cross += C``, so its
counts equal a port of esim.cpp bit for bit (given the same float32 L); the plain closed form
``floor(dL / C)`` (``exact=False``) differs from it only where dL/C is within float32 rounding of
an integer. :func:`esim_py_pair` ports the whole esim_py call, including a quirk found while
porting: ``init`` shares one buffer between ``last_img_`` and ``ref_values_`` (a shallow cv::Mat
copy), so within the first interval after (re-)initialisation every crossing moves the "previous
image" value too. Event times then bunch up (t_k = t0 + C*dt / (L1 - L_{k-1})) and the refractory
period *does* drop events of pixels with |dL| >~ 1.0 at dt = 1/120 s. That quirk is opt-in
(``alias=True``); the default per-pair mode is the closed form (the reference spec, section 9.3).

Extras, off by default (all seeded by ``SimulatorConfig.seed``): per-pixel threshold mismatch
(``sigma_c``: C per pixel ~ N(C, sigma_c), clipped at 0.01 C, drawn once), shot noise (Poisson,
``shot_noise_rate`` events per pixel per second, uniform time and polarity, reference untouched),
leak (``leak_rate`` positive events per pixel per second: the reference drifts down at
``leak_rate * C+`` per second, modelled exactly as a ramp added to L, with a random initial phase).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from ..config import SimulatorConfig
from ..errors import DataError
from .images import GRAY_WEIGHTS

TOLERANCE = 1e-6  # esim.cpp's kTolerance: |L1 - L0| below this emits nothing

# numba tries TBB first and warns when the installed TBB is too old; it then uses another layer
warnings.filterwarnings("ignore", message=".*TBB threading layer.*")


# --------------------------------------------------------------------------- events container


@dataclass
class Events:
    """A set of events. x, y: (N,) uint16; t: (N,) float64 s; p: (N,) int8 +1 / -1.
    ``height`` / ``width`` give the sensor size when known."""

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    p: np.ndarray
    height: int | None = None
    width: int | None = None

    def __post_init__(self) -> None:
        self.x = np.asarray(self.x, dtype=np.uint16)
        self.y = np.asarray(self.y, dtype=np.uint16)
        self.t = np.asarray(self.t, dtype=np.float64)
        self.p = np.asarray(self.p, dtype=np.int8)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def empty(cls, height: int | None = None, width: int | None = None) -> Events:
        return cls(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), height, width)

    @classmethod
    def concat(cls, parts: Sequence[Events], height: int | None = None,
               width: int | None = None) -> Events:
        if not parts:
            return cls.empty(height, width)
        h = height if height is not None else parts[0].height
        w = width if width is not None else parts[0].width
        return cls(np.concatenate([e.x for e in parts]), np.concatenate([e.y for e in parts]),
                   np.concatenate([e.t for e in parts]), np.concatenate([e.p for e in parts]), h, w)

    def take(self, idx: np.ndarray | slice) -> Events:
        return Events(self.x[idx], self.y[idx], self.t[idx], self.p[idx], self.height, self.width)

    def is_sorted(self) -> bool:
        return bool(np.all(np.diff(self.t) >= 0)) if len(self) > 1 else True

    def counts(self, height: int | None = None, width: int | None = None) -> np.ndarray:
        """All events as one (2, H, W) int32 image [neg, pos]."""
        h = height or self.height
        w = width or self.width
        if h is None or w is None:
            raise ValueError("Events.counts: sensor size unknown; pass height and width")
        return _bincount_image(self.x, self.y, self.p, int(h), int(w))


def _bincount_image(x: np.ndarray, y: np.ndarray, p: np.ndarray, h: int, w: int) -> np.ndarray:
    """(2, h, w) int32 counts [neg, pos]; positive = p > 0."""
    idx = (p > 0).astype(np.int64) * (h * w) + y.astype(np.int64) * w + x.astype(np.int64)
    return np.bincount(idx, minlength=2 * h * w).astype(np.int32).reshape(2, h, w)


# --------------------------------------------------------------------------- log intensity


def log_intensity(rgb: np.ndarray, eps: float = 1e-3) -> np.ndarray:
    """L = ln(gray + eps) -> float32 (...,), gray = 0.299 R + 0.587 G + 0.114 B on [0, 1].

    rgb: (..., 3) float in [0, 1] or uint8 (divided by 255 first). A (H, W) array is taken as
    gray already. Torch tensors are accepted (converted with ``.numpy()``)."""
    a = rgb.detach().cpu().numpy() if hasattr(rgb, "detach") else np.asarray(rgb)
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


# --------------------------------------------------------------------------- per-pair mode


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


# --------------------------------------------------------------------------- stream mode kernels


@nb.njit(cache=True)
def _count_kernel(L0, L1, ref, cpos, cneg, offsets):  # pragma: no cover - numba
    """Crossings per pixel: k >= 1 with ref + k*C+ <= L1 (rise) or ref - k*C- >= L1 (fall);
    written as running offsets: pixel i's events go to [offsets[i], offsets[i+1])."""
    offsets[0] = 0
    for i in range(L0.shape[0]):
        a = np.float64(L0[i])
        b = np.float64(L1[i])
        r = ref[i]
        k = 0
        if abs(b - a) > TOLERANCE:
            if b > a:
                C = cpos[i]
                if r + C <= b:
                    k = int((b - r) / C)
                    while r + (k + 1) * C <= b:
                        k += 1
                    while k > 0 and r + k * C > b:
                        k -= 1
            else:
                C = cneg[i]
                if r - C >= b:
                    k = int((r - b) / C)
                    while r - (k + 1) * C >= b:
                        k += 1
                    while k > 0 and r - k * C < b:
                        k -= 1
        offsets[i + 1] = offsets[i] + k


@nb.njit(cache=True)
def _fill_kernel(L0, L1, ref, cpos, cneg, last_t, t0, t1, refractory, offsets,
                 out_i, out_t, out_p, keep):  # pragma: no cover - numba
    """Write each pixel's crossings (time linear in L between the samples), apply the refractory
    period per pixel, move the reference by the number of crossings."""
    dt = t1 - t0
    for i in range(L0.shape[0]):
        start = offsets[i]
        cnt = offsets[i + 1] - start
        if cnt == 0:
            continue
        a = np.float64(L0[i])
        b = np.float64(L1[i])
        r = ref[i]
        last = last_t[i]
        up = b > a
        C = cpos[i] if up else cneg[i]
        sgn = 1.0 if up else -1.0
        inv = dt / (b - a)
        pol = 1 if up else -1
        for k in range(1, cnt + 1):
            frac = (r + sgn * k * C - a) * inv  # time since t0 of this crossing
            t = t0 + min(max(frac, 0.0), dt)
            j = start + k - 1
            out_i[j] = i
            out_t[j] = t
            out_p[j] = pol
            if t - last >= refractory:
                keep[j] = True
                last = t
            else:
                keep[j] = False
        ref[i] = r + sgn * cnt * C
        last_t[i] = last


@nb.njit(cache=True)
def _sort_small(t, ii, p, s, e):  # pragma: no cover - numba
    """Stable in-place sort of t[s:e] (with ii, p): insertion sort, or merge sort when long."""
    if e - s <= 64:
        for a in range(s + 1, e):
            tv = t[a]
            iv = ii[a]
            pv = p[a]
            c = a - 1
            while c >= s and t[c] > tv:
                t[c + 1] = t[c]
                ii[c + 1] = ii[c]
                p[c + 1] = p[c]
                c -= 1
            t[c + 1] = tv
            ii[c + 1] = iv
            p[c + 1] = pv
    else:
        o = np.argsort(t[s:e], kind="mergesort")
        ts_ = t[s:e].copy()
        is_ = ii[s:e].copy()
        ps_ = p[s:e].copy()
        for a in range(e - s):
            t[s + a] = ts_[o[a]]
            ii[s + a] = is_[o[a]]
            p[s + a] = ps_[o[a]]


@nb.njit(cache=True)
def _sorted_events(idx, ts, ps, keep, t0, t1, width):  # pragma: no cover - numba
    """Kept events in time order (stable: ties keep pixel order) -> x, y, t, p.

    Two-level bucket sort on time, cache-friendly: a counting sort into ~m/512 coarse bins
    (few write streams), then inside each bin (which fits in cache) a counting sort into
    sub-buckets of ~2 events and an insertion sort of each. Linear time for spread-out times;
    a dense cluster of distinct times falls back to merge sort inside its sub-bucket."""
    n = idx.shape[0]
    m = 0
    for j in range(n):
        if keep[j]:
            m += 1
    span = t1 - t0
    B = min(4096, max(1, m // 512))
    scale = B / span if span > 0 else 0.0
    start = np.zeros(B + 1, np.int64)
    key = np.empty(n, np.int32)
    for j in range(n):
        if keep[j]:
            k = int((ts[j] - t0) * scale)
            k = 0 if k < 0 else (B - 1 if k >= B else k)
            key[j] = k
            start[k + 1] += 1
    for b in range(B):
        start[b + 1] += start[b]
    pos = start[:-1].copy()
    ii = np.empty(m, np.int32)
    t = np.empty(m, np.float64)
    p = np.empty(m, np.int8)
    for j in range(n):
        if keep[j]:
            q = pos[key[j]]
            pos[key[j]] = q + 1
            ii[q] = idx[j]
            t[q] = ts[j]
            p[q] = ps[j]
    big = 0
    for b in range(B):
        big = max(big, start[b + 1] - start[b])
    ti = np.empty(big, np.float64)
    iti = np.empty(big, np.int32)
    pti = np.empty(big, np.int8)
    sub = np.zeros(big // 2 + 2, np.int64)
    subk = np.empty(big, np.int64)
    for b in range(B):
        s = start[b]
        e = start[b + 1]
        size = e - s
        if size <= 64:
            _sort_small(t, ii, p, s, e)
            continue
        nb2 = size // 2
        lo = t0 + b / scale
        sc2 = nb2 * scale
        sub[: nb2 + 1] = 0
        for a in range(s, e):
            k = int((t[a] - lo) * sc2)
            k = 0 if k < 0 else (nb2 - 1 if k >= nb2 else k)
            subk[a - s] = k
            sub[k + 1] += 1
        for k in range(nb2):
            sub[k + 1] += sub[k]
        for a in range(s, e):
            k = subk[a - s]
            q = sub[k]
            sub[k] = q + 1
            ti[q] = t[a]
            iti[q] = ii[a]
            pti[q] = p[a]
        q0 = 0
        for k in range(nb2):  # sub[k] is now the end of sub-bucket k
            q1 = sub[k]
            for a in range(q0, q1):
                t[s + a] = ti[a]
                ii[s + a] = iti[a]
                p[s + a] = pti[a]
            if q1 - q0 > 64:
                _sort_small(t, ii, p, s + q0, s + q1)
            elif q1 - q0 > 1:  # insertion sort, inlined: calls with array arguments are costly
                for a in range(s + q0 + 1, s + q1):
                    tv = t[a]
                    iv = ii[a]
                    pv = p[a]
                    c = a - 1
                    while c >= s + q0 and t[c] > tv:
                        t[c + 1] = t[c]
                        ii[c + 1] = ii[c]
                        p[c + 1] = p[c]
                        c -= 1
                    t[c + 1] = tv
                    ii[c + 1] = iv
                    p[c + 1] = pv
            q0 = q1
    x = np.empty(m, np.uint16)
    y = np.empty(m, np.uint16)
    for a in range(m):
        x[a] = ii[a] % width
        y[a] = ii[a] // width
    return x, y, t, p


# --------------------------------------------------------------------------- the simulator


class EventSimulator:
    """Stateful ESIM simulator over (H, W) log-intensity samples.

    ``init(L0, t0)`` sets the reference (no events); each ``step(L1, t1)`` returns the
    :class:`Events` of (t_prev, t1], sorted by time. L arrays are float32 or float64 (H, W)."""

    def __init__(self, cfg: SimulatorConfig, height: int, width: int):
        self.cfg = cfg
        self.height = int(height)
        self.width = int(width)
        self.rng = np.random.default_rng(cfg.seed)
        n = self.height * self.width
        if cfg.sigma_c > 0:
            self.c_pos = np.maximum(cfg.c_pos + cfg.sigma_c * self.rng.standard_normal(n), 0.01 * cfg.c_pos)
            self.c_neg = np.maximum(cfg.c_neg + cfg.sigma_c * self.rng.standard_normal(n), 0.01 * cfg.c_neg)
        else:
            self.c_pos = np.full(n, float(cfg.c_pos))
            self.c_neg = np.full(n, float(cfg.c_neg))
        self.ref: np.ndarray | None = None
        self.last_t = np.full(n, -np.inf)
        self.L_prev: np.ndarray | None = None
        self.t_prev = 0.0
        self.t_init = 0.0
        self.samples = 0

    @property
    def initialized(self) -> bool:
        return self.ref is not None

    def _flat(self, L: np.ndarray) -> np.ndarray:
        a = np.asarray(L)
        if a.shape != (self.height, self.width):
            raise ValueError(f"EventSimulator: expected L of shape {(self.height, self.width)}, "
                             f"got {a.shape}")
        if a.dtype not in (np.float32, np.float64):
            a = a.astype(np.float32)
        return np.ascontiguousarray(a).ravel()

    def _leak(self, L: np.ndarray, t: float) -> np.ndarray:
        if self.cfg.leak_rate <= 0:
            return L
        return L.astype(np.float64) + self.cfg.leak_rate * self.c_pos * (t - self.t_init)

    def init(self, L0: np.ndarray, t0: float) -> None:
        """Set the per-pixel reference from the first sample; emits nothing."""
        a = self._flat(L0)
        self.ref = a.astype(np.float64).copy()
        if self.cfg.leak_rate > 0:  # random leak phase so pixels do not leak in lockstep
            self.ref -= self.rng.random(self.ref.shape[0]) * self.c_pos
        self.L_prev = a.copy()
        self.t_prev = float(t0)
        self.t_init = float(t0)
        self.last_t[:] = -np.inf
        self.samples = 1

    def step(self, L1: np.ndarray, t1: float) -> Events:
        """Advance to the sample L1 (H, W) at time t1 > t_prev; -> events of (t_prev, t1]."""
        if self.ref is None:
            raise RuntimeError("EventSimulator.step before init")
        t1 = float(t1)
        if not t1 > self.t_prev:
            raise DataError(f"simulator: sample times must increase, got {t1} after {self.t_prev}")
        b = self._flat(L1)
        a_eff = self._leak(self.L_prev, self.t_prev)
        b_eff = self._leak(b, t1)
        n = b.shape[0]
        offsets = np.empty(n + 1, dtype=np.int64)
        _count_kernel(a_eff, b_eff, self.ref, self.c_pos, self.c_neg, offsets)
        total = int(offsets[-1])
        out_i = np.empty(total, dtype=np.int32)
        out_t = np.empty(total, dtype=np.float64)
        out_p = np.empty(total, dtype=np.int8)
        keep = np.empty(total, dtype=np.bool_)
        _fill_kernel(a_eff, b_eff, self.ref, self.c_pos, self.c_neg, self.last_t, self.t_prev, t1,
             float(self.cfg.refractory), offsets, out_i, out_t, out_p, keep)
        if self.cfg.shot_noise_rate > 0:
            out_i, out_t, out_p, keep = self._add_noise(out_i, out_t, out_p, keep, t1)
        x, y, t, p = _sorted_events(out_i, out_t, out_p, keep, self.t_prev, t1, self.width)
        self.L_prev = b.copy()
        self.t_prev = t1
        self.samples += 1
        return Events(x, y, t, p, self.height, self.width)

    def _add_noise(self, out_i, out_t, out_p, keep, t1):
        n_px = self.height * self.width
        k = int(self.rng.poisson(self.cfg.shot_noise_rate * n_px * (t1 - self.t_prev)))
        if k == 0:
            return out_i, out_t, out_p, keep
        ni = self.rng.integers(0, n_px, k).astype(np.int32)
        nt = self.t_prev + (t1 - self.t_prev) * (1.0 - self.rng.random(k))  # in (t_prev, t1]
        np_ = np.where(self.rng.random(k) < 0.5, 1, -1).astype(np.int8)
        return (np.concatenate([out_i, ni]), np.concatenate([out_t, nt]),
                np.concatenate([out_p, np_]), np.concatenate([keep, np.ones(k, np.bool_)]))


# --------------------------------------------------------------------------- sequences


@dataclass
class IntervalResult:
    """Events and counts of one frame interval (t_{i-1}, t_i]; entry 0 is the first frame."""

    index: int
    events: Events | None  # None in pairs mode
    counts: np.ndarray  # (2, H, W) int32 [neg, pos]
    samples: int  # samples (renders / frames) used for this interval, the end frame included


@dataclass
class SimulationResult:
    events: Events | None
    counts: np.ndarray  # (N, 2, H, W) int32
    timestamps: np.ndarray  # (N,)
    attrs: dict[str, Any] = field(default_factory=dict)


def sampling_attrs(cfg: SimulatorConfig, mode: str, source: str, esim_py: bool = False) -> dict[str, Any]:
    """Attributes that record how a sequence was simulated (stored in the HDF5 files)."""
    if mode == "pairs" and esim_py:
        sampling = ("pairs: each consecutive frame pair on its own, esim_py exactly (uint8 gray, "
                    "shared-buffer refractory quirk, dt = 1/120 s)")
    elif mode == "pairs":
        sampling = "pairs: each consecutive frame pair on its own (authors' ESIM use), closed form"
    elif source == "scene":
        sampling = (f"scene renders, fixed {cfg.upsample} samples per interval" if cfg.upsample > 0
                    else f"scene renders, adaptive: {cfg.adaptive_quantile:g} quantile of |dL| <= "
                         f"{cfg.max_log_step:g} C between samples, at most {cfg.max_samples} per interval")
    else:
        sampling = "frames; log intensity linear in time between frames (no extra samples needed)"
        if cfg.upsample > 0:
            sampling += f"; upsample {cfg.upsample} has no effect here (the same linear model)"
    return {"mode": mode, "sampling": sampling, "source": source, "c_pos": cfg.c_pos,
            "c_neg": cfg.c_neg, "refractory": cfg.refractory, "log_eps": cfg.log_eps,
            "sigma_c": cfg.sigma_c, "shot_noise_rate": cfg.shot_noise_rate,
            "leak_rate": cfg.leak_rate, "seed": cfg.seed}


def iter_frames_events(frame_fn: Callable[[int], np.ndarray], timestamps: np.ndarray,
                       cfg: SimulatorConfig, mode: str = "stream", esim_py: bool = False
                       ) -> Iterator[IntervalResult]:
    """Events of a real RGB sequence: ``frame_fn(i) -> (H, W, 3)`` RGB (uint8 or float).

    Stream mode treats log intensity as linear in time between frames, which is the simulator's
    own model, so no sub-frames are needed (an up-sampling factor would give the same events).
    ``esim_py=True`` (pairs mode, uint8 frames): esim_py exactly, i.e. uint8-rounded OpenCV gray
    and :func:`esim_py_pair` with its buffer-sharing quirk, at dt = 1/120 s as the authors' script.
    Yields one :class:`IntervalResult` per frame (entry 0: zeros)."""
    ts = np.asarray(timestamps, dtype=np.float64)
    L_prev = None
    sim = None
    for i in range(len(ts)):
        img = frame_fn(i)
        if esim_py and np.asarray(img).dtype == np.uint8:
            L = esim_py_log_image(img, cfg.log_eps, rgb=True)
        else:
            L = log_intensity(img, cfg.log_eps)
        h, w = L.shape
        if i == 0:
            if mode == "stream":
                sim = EventSimulator(cfg, h, w)
                sim.init(L, ts[0])
            L_prev = L
            yield IntervalResult(0, Events.empty(h, w) if mode == "stream" else None,
                                 np.zeros((2, h, w), np.int32), 1)
            continue
        if mode == "pairs" and esim_py:
            c = esim_py_pair(L_prev, L, cfg.c_pos, cfg.c_neg, cfg.refractory, alias=True).counts()
            L_prev = L
            yield IntervalResult(i, None, c, 1)
        elif mode == "pairs":
            c = pair_counts(L_prev, L, cfg.c_pos, cfg.c_neg, is_log=True)
            L_prev = L
            yield IntervalResult(i, None, c, 1)
        else:
            ev = sim.step(L, ts[i])
            yield IntervalResult(i, ev, ev.counts(), 1)


def iter_scene_events(scene: Any, camera: Any, timestamps: np.ndarray, cfg: SimulatorConfig,
                      mode: str = "stream", supersample: int = 1) -> Iterator[IntervalResult]:
    """Events of a synthetic scene (``Scene.render(c2w, camera, supersample=k) -> (rgb, depth)``,
    ``Scene.pose_at(t) -> (4, 4)``), rendered at the frame times and at sub-frame times.

    ``cfg.upsample = K > 0``: K - 1 evenly spaced sub-frames per interval. ``K = 0``: adaptive
    bisection: a span is halved while the ``cfg.adaptive_quantile`` quantile of |dL| between its
    ends exceeds ``cfg.max_log_step * min(C)``, up to ``cfg.max_samples`` samples per interval
    (rounded down to a power of two). A quantile below 1 is needed in practice: at an occlusion
    edge the rendered intensity jumps, so its |dL| never shrinks however fine the sampling; those
    pixels get their events at linearly interpolated times. Pairs mode renders only the frames."""
    ts = np.asarray(timestamps, dtype=np.float64)

    def render_L(t: float) -> np.ndarray:
        rgb, _ = scene.render(scene.pose_at(float(t)), camera, supersample=supersample)
        return log_intensity(rgb, cfg.log_eps)

    if mode == "pairs":
        yield from iter_frames_events(lambda i: scene.render(scene.pose_at(float(ts[i])), camera,
                                                             supersample=supersample)[0], ts, cfg, "pairs")
        return
    thr = cfg.max_log_step * min(cfg.c_pos, cfg.c_neg)
    max_depth = int(np.floor(np.log2(max(1, cfg.max_samples))))
    q = float(cfg.adaptive_quantile)
    L_prev = render_L(ts[0])
    h, w = L_prev.shape
    sim = EventSimulator(cfg, h, w)
    sim.init(L_prev, ts[0])
    yield IntervalResult(0, Events.empty(h, w), np.zeros((2, h, w), np.int32), 1)
    for i in range(1, len(ts)):
        ta, tb = ts[i - 1], ts[i]
        L_end = render_L(tb)
        if cfg.upsample > 0:
            samples = [(ta + (tb - ta) * k / cfg.upsample, None) for k in range(1, cfg.upsample)]
            samples.append((tb, L_end))
        else:
            samples = list(_bisect(render_L, ta, L_prev, tb, L_end, thr, max_depth, q))
        parts = []
        for t, L in samples:
            if L is None:
                L = render_L(t)
            parts.append(sim.step(L, t))
        L_prev = L_end
        ev = Events.concat(parts, h, w)
        yield IntervalResult(i, ev, ev.counts(), len(samples))


def _step_size(La: np.ndarray, Lb: np.ndarray, q: float) -> float:
    d = np.abs(Lb.astype(np.float64) - La).ravel()
    if q >= 1.0:
        return float(d.max())
    k = min(d.size - 1, int(np.ceil(q * d.size)) - 1)
    return float(np.partition(d, max(k, 0))[max(k, 0)])


def _bisect(render_L, ta, La, tb, Lb, thr, depth, q) -> Iterator[tuple[float, np.ndarray]]:
    """Samples in (ta, tb], in time order, until the q-quantile of |dL| <= thr between
    neighbours or ``depth`` halvings are used up."""
    if depth > 0 and thr > 0 and _step_size(La, Lb, q) > thr:
        tm = 0.5 * (ta + tb)
        Lm = render_L(tm)
        yield from _bisect(render_L, ta, La, tm, Lm, thr, depth - 1, q)
        yield from _bisect(render_L, tm, Lm, tb, Lb, thr, depth - 1, q)
    else:
        yield tb, Lb


def simulate_sequence(timestamps: np.ndarray, cfg: SimulatorConfig, *,
                      frame_fn: Callable[[int], np.ndarray] | None = None, scene: Any = None,
                      camera: Any = None, mode: str = "stream", supersample: int = 1) -> SimulationResult:
    """Simulate a whole sequence in memory (for small ones; the CLI streams to disk instead).

    Give ``frame_fn(i) -> RGB`` for a real sequence, or ``scene`` and ``camera`` for a synthetic
    one. Returns all events (stream mode; None in pairs mode), the (N, 2, H, W) int32 event
    images (entry i = events in (t_{i-1}, t_i], entry 0 = zeros) and the sampling attributes."""
    if mode not in ("stream", "pairs"):
        raise ValueError(f"mode must be 'stream' or 'pairs', got {mode!r}")
    if scene is not None:
        it = iter_scene_events(scene, camera, timestamps, cfg, mode, supersample)
        source = "scene"
    elif frame_fn is not None:
        it = iter_frames_events(frame_fn, timestamps, cfg, mode)
        source = "frames"
    else:
        raise ValueError("simulate_sequence: give frame_fn or scene + camera")
    parts, counts, n_samples = [], [], 0
    for r in it:
        counts.append(r.counts)
        n_samples += r.samples
        if r.events is not None:
            parts.append(r.events)
    attrs = sampling_attrs(cfg, mode, source)
    attrs["samples"] = n_samples
    events = Events.concat(parts) if mode == "stream" else None
    return SimulationResult(events, np.stack(counts), np.asarray(timestamps, np.float64), attrs)
