"""The ESIM event camera simulator, stream mode: :class:`EventSimulator` and its Numba kernels.

Model (ESIM, Rebecq et al. 2018; ``esim_py`` of rpg_vid2e):

* log intensity ``L = ln(gray + eps)`` (:mod:`evennicer.events.intensity`);
* a per-pixel reference level, set from the first sample (which emits nothing);
* L is linear in time between consecutive samples; every crossing of ``ref + C+`` (or
  ``ref - C-``) emits one event at its own interpolated time and moves the reference by one C;
* a crossing within ``refractory`` seconds of the pixel's previous *emitted* event is dropped,
  while the reference still moves;
* the events of each :meth:`EventSimulator.step` are sorted by time (stable: ties keep pixel order).

Levels and ties. Each pixel keeps its *base*, the first sample (float64; less a random phase with
leak), and two integers, the positive and negative crossings so far (``n_up``, ``n_down``); the
reference is never a running float sum. It sits at ``base + offset``, with
``offset = (n_up - n_down) * C`` when C+ == C- (so it depends on the net level alone and is
exactly 0.0 at net level 0), else ``n_up * C+ - n_down * C-``: one float64 product of an integer
and C (two and a difference). With ``d = L - base`` (float64), a rise reaches every level whose
offset is ``<= d`` and a fall every level whose offset is ``>= d``: a sample exactly on a level
reaches it, from either side (as esim.cpp's ``cross <= L``). So a pixel that comes back exactly to
its first value (8-bit frames do it all the time) always lands on level 0 and fires that
crossing; every tie is decided by the same comparison every time, and the crossings do not depend
on the path taken to a level or on how a stretch of the sequence is cut into steps (event times
agree to rounding): there is no summation order to matter. esim.cpp's float32 running sum instead
settles such ties by its rounding (on 8-bit frames it misses some returns to level 0). The
per-pair mode, :mod:`evennicer.events.pairs`, reproduces esim.cpp's running sum on purpose.

Extras, off by default (all seeded by ``SimulatorConfig.seed``): per-pixel threshold mismatch
(``sigma_c``: C per pixel ~ N(C, sigma_c), clipped at 0.01 C, drawn once), shot noise (Poisson,
``shot_noise_rate`` events per pixel per second, uniform time and polarity, reference untouched),
leak (``leak_rate`` positive events per pixel per second: the reference drifts down at
``leak_rate * C+`` per second, modelled exactly as a ramp added to L, with a random initial phase),
drifting thresholds (``c_drift``: both C scaled by ``1 + c_drift (t - t0)``, clipped at 0.01,
held over each step; before a step the reference is re-based to its current level, so the counts
restart at the new C and the level is kept; the leak ramp keeps the initial C).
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
# error_model="numpy": no zero-division checks in the loops (divisors are never zero here).


@nb.njit(inline="always")
def _offset(up, down, cp, cn):  # pragma: no cover - numba
    """The reference's offset above the pixel's base after ``up`` positive and ``down`` negative
    crossings: ``(up - down) * C`` when C+ == C- (a function of the net level alone: exactly 0.0
    at net level 0), else ``up * C+ - down * C-``. A product of integers and C, never a sum."""
    if cp == cn:
        return np.float64(up - down) * cp
    return np.float64(up) * cp - np.float64(down) * cn


@nb.njit(cache=True, error_model="numpy")
def _crossings_sym(a, b, base, n_up, n_down, C, cnt):  # pragma: no cover - numba
    """Signed crossings per pixel (+ rise, - fall) -> cnt, for one C = C+ = C- for all pixels;
    returns the total. Level j sits at offset j * C; with d = b - base, jf = the largest j with
    j * C <= d and jc = the smallest with j * C >= d (one division, then exact checks). A rise
    from net level n crosses n+1 .. jf, a fall n-1 .. jc. Branch-light, so it vectorizes."""
    total = 0
    for i in range(a.shape[0]):
        ai = np.float64(a[i])
        bi = np.float64(b[i])
        d = bi - base[i]
        lev = n_up[i] - n_down[i]
        jf = np.int64(np.floor(d / C))
        if np.float64(jf + 1) * C <= d:
            jf += 1
        if np.float64(jf) * C > d:
            jf -= 1
        jc = jf + 1 if np.float64(jf) * C != d else jf
        diff = bi - ai
        k = 0
        if diff > TOLERANCE:
            k = max(0, jf - lev)
        elif diff < -TOLERANCE:
            k = min(0, jc - lev)
        cnt[i] = k
        total += abs(k)
    return total


@nb.njit(cache=True, error_model="numpy")
def _crossings(a, b, base, n_up, n_down, cpos, cneg, cnt):  # pragma: no cover - numba
    """Signed crossings per pixel for per-pixel C+ and C- (mismatch, or C+ != C-) -> cnt;
    returns the total. With d = b - base: a rise crosses the most levels j with
    offset(up + j, down) <= d, a fall the most with offset(up, down + j) >= d. An estimate from
    one division, then exact comparisons (offset is monotone in j)."""
    total = 0
    for i in range(a.shape[0]):
        ai = np.float64(a[i])
        bi = np.float64(b[i])
        k = 0
        if abs(bi - ai) > TOLERANCE:
            u = n_up[i]
            w = n_down[i]
            cp = cpos[i]
            cn = cneg[i]
            d = bi - base[i]
            if bi > ai:
                if _offset(u + 1, w, cp, cn) <= d:
                    k = max(1, int((d - _offset(u, w, cp, cn)) / cp))
                    while _offset(u + k + 1, w, cp, cn) <= d:
                        k += 1
                    while k > 1 and _offset(u + k, w, cp, cn) > d:
                        k -= 1
            elif _offset(u, w + 1, cp, cn) >= d:
                k = max(1, int((_offset(u, w, cp, cn) - d) / cn))
                while _offset(u, w + k + 1, cp, cn) >= d:
                    k += 1
                while k > 1 and _offset(u, w + k, cp, cn) < d:
                    k -= 1
                k = -k
        cnt[i] = k
        total += abs(k)
    return total


@nb.njit(cache=True)
def _sort_long(x, y, t, p, s, e):  # pragma: no cover - numba
    """Stable sort of t[s:e] (with x, y, p) by merge sort: for a long bucket (a dense cluster)."""
    o = np.argsort(t[s:e], kind="mergesort")
    ts_ = t[s:e].copy()
    xs_ = x[s:e].copy()
    ys_ = y[s:e].copy()
    ps_ = p[s:e].copy()
    for a in range(e - s):
        t[s + a] = ts_[o[a]]
        x[s + a] = xs_[o[a]]
        y[s + a] = ys_[o[a]]
        p[s + a] = ps_[o[a]]


@nb.njit(cache=True, error_model="numpy")
def _step_kernel(a, b, base, n_up, n_down, cpos, cneg, c_sym, last_t, t0, t1, refractory, width,
                 cnt):  # pragma: no cover - numba
    """One simulator step: the events of (t0, t1] as x, y, t, p sorted by time (stable: equal
    times keep pixel order, then crossing order); n_up, n_down and last_t move on.

    1. crossings per pixel (``_crossings_sym`` when ``c_sym`` > 0 is the one C of all pixels,
       else ``_crossings``);
    2. each crossing's time (L linear in time from a to b, clipped to [t0, t1]) and the
       refractory test, in pixel order: time, time bucket (~one event per bucket) and pixel
       (row << 16 | column, sign bit = negative polarity) of each kept event;
    3. a counting sort on the bucket, then an insertion sort inside each bucket (merge sort
       past 64 events)."""
    n = a.shape[0]
    if c_sym > 0:
        total = _crossings_sym(a, b, base, n_up, n_down, c_sym, cnt)
    else:
        total = _crossings(a, b, base, n_up, n_down, cpos, cneg, cnt)
    dt = t1 - t0
    nbk = max(1, total)
    scale = nbk / dt
    start = np.zeros(nbk + 1, np.int32)
    et = np.empty(total, np.float64)
    ek = np.empty(total, np.int32)
    ec = np.empty(total, np.int32)
    m = 0
    px = 0
    py = 0
    for i in range(n):
        k = cnt[i]
        if k != 0:
            ai = np.float64(a[i])
            inv = dt / (np.float64(b[i]) - ai)
            bi = base[i]
            u = n_up[i]
            w = n_down[i]
            cp = cpos[i]
            cn = cneg[i]
            last = last_t[i]
            code = (py << 16) | px
            kk = k
            if k < 0:
                code |= -2147483648  # sign bit: negative polarity
                kk = -k
            for q in range(1, kk + 1):
                off = _offset(u + q, w, cp, cn) if k > 0 else _offset(u, w + q, cp, cn)
                t = t0 + min(max((bi + off - ai) * inv, 0.0), dt)
                if t - last >= refractory:
                    last = t
                    j = min(int((t - t0) * scale), nbk - 1)
                    start[j + 1] += 1
                    et[m] = t
                    ek[m] = j
                    ec[m] = code
                    m += 1
            if k > 0:
                n_up[i] = u + kk
            else:
                n_down[i] = w + kk
            last_t[i] = last
        px += 1
        if px == width:
            px = 0
            py += 1
    for j in range(nbk):
        start[j + 1] += start[j]
    pos = start[:-1].copy()
    xs = np.empty(m, np.uint16)
    ys = np.empty(m, np.uint16)
    ts = np.empty(m, np.float64)
    ps = np.empty(m, np.int8)
    for e in range(m):
        j = ek[e]
        s = pos[j]
        pos[j] = s + 1
        c = ec[e]
        ts[s] = et[e]
        xs[s] = c & 0xFFFF
        ys[s] = (c >> 16) & 0x7FFF
        ps[s] = -1 if c < 0 else 1
    for j in range(nbk):
        s0 = start[j]
        e0 = start[j + 1]
        if e0 - s0 > 64:
            _sort_long(xs, ys, ts, ps, s0, e0)
            continue
        for r in range(s0 + 1, e0):  # insertion sort, inlined (a call per bucket costs)
            tv = ts[r]
            if ts[r - 1] <= tv:
                continue
            xv = xs[r]
            yv = ys[r]
            pv = ps[r]
            c = r - 1
            while c >= s0 and ts[c] > tv:
                ts[c + 1] = ts[c]
                xs[c + 1] = xs[c]
                ys[c + 1] = ys[c]
                ps[c + 1] = ps[c]
                c -= 1
            ts[c + 1] = tv
            xs[c + 1] = xv
            ys[c + 1] = yv
            ps[c + 1] = pv
    return xs, ys, ts, ps


# --------------------------------------------------------------------------- the simulator


class EventSimulator:
    """Stateful ESIM simulator over (H, W) log-intensity samples.

    ``init(L0, t0)`` sets the reference (no events); each ``step(L1, t1)`` returns the
    :class:`Events` of (t_prev, t1], sorted by time. L arrays are float32 or float64 (H, W)."""

    def __init__(self, cfg: SimulatorConfig, height: int, width: int):
        self.cfg = cfg
        self.height = int(height)
        self.width = int(width)
        if self.height > 32767 or self.width > 65535:
            raise ValueError(f"EventSimulator: sensor {width}x{height} too large (at most 65535x32767)")
        self.rng = np.random.default_rng(cfg.seed)
        n = self.height * self.width
        if cfg.sigma_c > 0:
            self.c_pos = np.maximum(cfg.c_pos + cfg.sigma_c * self.rng.standard_normal(n), 0.01 * cfg.c_pos)
            self.c_neg = np.maximum(cfg.c_neg + cfg.sigma_c * self.rng.standard_normal(n), 0.01 * cfg.c_neg)
        else:
            self.c_pos = np.full(n, float(cfg.c_pos))
            self.c_neg = np.full(n, float(cfg.c_neg))
        self._c_pos0, self._c_neg0 = self.c_pos.copy(), self.c_neg.copy()  # C at t0 (c_drift)
        # one C for every pixel and both polarities: the vectorized crossing count
        self._c_sym0 = float(cfg.c_pos) if cfg.sigma_c <= 0 and cfg.c_pos == cfg.c_neg else 0.0
        self._c_sym = self._c_sym0
        self.base: np.ndarray | None = None  # float64 (n,): the first sample (less the leak phase)
        self.n_up = np.zeros(n, np.int64)  # positive / negative crossings so far (refractory or not)
        self.n_down = np.zeros(n, np.int64)
        self.last_t = np.full(n, -np.inf)
        self.L_prev: np.ndarray | None = None
        self.t_prev = 0.0
        self.t_init = 0.0
        self.samples = 0
        self._cnt: np.ndarray | None = None  # scratch: signed crossings per pixel

    @property
    def initialized(self) -> bool:
        return self.base is not None

    @property
    def ref(self) -> np.ndarray | None:
        """The current reference level per pixel (float64 (H*W,)): base + offset(n_up, n_down)."""
        if self.base is None:
            return None
        up, down = self.n_up.astype(np.float64), self.n_down.astype(np.float64)
        off = np.where(self.c_pos == self.c_neg, (up - down) * self.c_pos,
                       up * self.c_pos - down * self.c_neg)
        return self.base + off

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
        return L.astype(np.float64) + self.cfg.leak_rate * self._c_pos0 * (t - self.t_init)

    def _drift(self, t: float) -> None:
        """``c_drift``: re-base the reference at its current level and set C for a step from t."""
        f = max(1.0 + self.cfg.c_drift * (t - self.t_init), 0.01)
        self.base = self.ref
        self.n_up[:] = 0
        self.n_down[:] = 0
        self.c_pos, self.c_neg = self._c_pos0 * f, self._c_neg0 * f
        if self._c_sym:
            self._c_sym = float(self.c_pos[0])

    def init(self, L0: np.ndarray, t0: float) -> None:
        """Set the per-pixel reference from the first sample; emits nothing."""
        a = self._flat(L0)
        self.c_pos, self.c_neg = self._c_pos0.copy(), self._c_neg0.copy()
        self._c_sym = self._c_sym0
        self.base = a.astype(np.float64)
        if self.cfg.leak_rate > 0:  # random leak phase so pixels do not leak in lockstep
            self.base -= self.rng.random(self.base.shape[0]) * self.c_pos
        self.n_up[:] = 0
        self.n_down[:] = 0
        self.L_prev = a.copy()
        self.t_prev = float(t0)
        self.t_init = float(t0)
        self.last_t[:] = -np.inf
        self.samples = 1

    def step(self, L1: np.ndarray, t1: float) -> Events:
        """Advance to the sample L1 (H, W) at time t1 > t_prev; -> events of (t_prev, t1]."""
        if self.base is None:
            raise RuntimeError("EventSimulator.step before init")
        t1 = float(t1)
        if not t1 > self.t_prev:
            raise DataError(f"simulator: sample times must increase, got {t1} after {self.t_prev}")
        b = self._flat(L1)
        if self.cfg.c_drift != 0:
            self._drift(self.t_prev)
        a_eff = self._leak(self.L_prev, self.t_prev)
        b_eff = self._leak(b, t1)
        if self._cnt is None:
            self._cnt = np.empty(b.shape[0], np.int32)
        x, y, t, p = _step_kernel(a_eff, b_eff, self.base, self.n_up, self.n_down, self.c_pos,
                                  self.c_neg, self._c_sym, self.last_t, self.t_prev, t1,
                                  float(self.cfg.refractory), self.width, self._cnt)
        if self.cfg.shot_noise_rate > 0:
            x, y, t, p = self._add_noise(x, y, t, p, t1)
        self.L_prev = b.copy()
        self.t_prev = t1
        self.samples += 1
        return Events(x, y, t, p, self.height, self.width)

    def _add_noise(self, x, y, t, p, t1):
        """Shot noise merged into the (sorted) events: stable, so noise follows equal times."""
        n_px = self.height * self.width
        k = int(self.rng.poisson(self.cfg.shot_noise_rate * n_px * (t1 - self.t_prev)))
        if k == 0:
            return x, y, t, p
        ni = self.rng.integers(0, n_px, k)
        nt = self.t_prev + (t1 - self.t_prev) * (1.0 - self.rng.random(k))  # in (t_prev, t1]
        np_ = np.where(self.rng.random(k) < 0.5, 1, -1).astype(np.int8)
        t = np.concatenate([t, nt])
        o = np.argsort(t, kind="stable")
        return (np.concatenate([x, (ni % self.width).astype(np.uint16)])[o],
                np.concatenate([y, (ni // self.width).astype(np.uint16)])[o], t[o],
                np.concatenate([p, np_])[o])
