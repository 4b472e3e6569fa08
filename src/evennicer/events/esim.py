"""The ESIM event camera simulator, stream mode: :class:`EventSimulator` and its Numba kernels.

Model (ESIM, Rebecq et al. 2018; ``esim_py`` of rpg_vid2e):

* log intensity ``L = ln(gray + eps)`` (:mod:`evennicer.events.intensity`);
* a per-pixel reference level, set from the first sample (which emits nothing);
* L is linear in time between consecutive samples; every crossing of ``ref + C+`` (or
  ``ref - C-``) emits one event at its own interpolated time and moves the reference by one C;
* a crossing within ``refractory`` seconds of the pixel's previous *emitted* event is dropped,
  while the reference still moves;
* the events of each :meth:`EventSimulator.step` are sorted by time (stable: ties keep pixel order).

Numerics. The simulator keeps the reference in float64 and places the k-th level at
``ref + k*C`` (a product, no running sum), so it does not drift. (The per-pair mode,
:mod:`evennicer.events.pairs`, reproduces esim.cpp's float32 running sum instead.)

Extras, off by default (all seeded by ``SimulatorConfig.seed``): per-pixel threshold mismatch
(``sigma_c``: C per pixel ~ N(C, sigma_c), clipped at 0.01 C, drawn once), shot noise (Poisson,
``shot_noise_rate`` events per pixel per second, uniform time and polarity, reference untouched),
leak (``leak_rate`` positive events per pixel per second: the reference drifts down at
``leak_rate * C+`` per second, modelled exactly as a ramp added to L, with a random initial phase).
"""

from __future__ import annotations

import warnings

import numba as nb
import numpy as np

from ..config import SimulatorConfig
from ..errors import DataError
from .eventset import Events

TOLERANCE = 1e-6  # esim.cpp's kTolerance: |L1 - L0| below this emits nothing

# numba tries TBB first and warns when the installed TBB is too old; it then uses another layer
warnings.filterwarnings("ignore", message=".*TBB threading layer.*")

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
