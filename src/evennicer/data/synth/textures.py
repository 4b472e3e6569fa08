"""Procedural colour textures, evaluated at surface coordinates (s, t) in metres.

(s, t) are coordinates in the primitive's own frame (see ``scene._face_coords``), so a surface
point has one colour whatever the viewpoint. A texture is a JSON-serialisable dict with a
``type`` and parameters; :func:`albedo` evaluates it. Noise is value noise looked up in one fixed
random table (deterministic, independent of any global random state); each texture's ``seed``
offsets its coordinates so textures are decorrelated.

Types: ``plain`` (low texture), ``noise`` (fractal blotches), ``wood`` (planks and grain),
``tiles`` (grout grid, per-tile tint), ``stripes``, ``checker``, ``speckle`` (terrazzo/carpet),
``poster`` (frame, background and a few coloured shapes).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TABLE_N = 256
_TABLE = np.random.default_rng(20231212).random((_TABLE_N, _TABLE_N)).astype(np.float32)


_FLAT = _TABLE.ravel()
_OFFSETS: dict[int, tuple[float, float]] = {}


def _offset(seed: int) -> tuple[float, float]:
    """Coordinate offset of a texture seed (cached: called for every texture evaluation)."""
    seed = int(seed)
    hit = _OFFSETS.get(seed)
    if hit is None:
        r = np.random.default_rng(seed & 0x7FFFFFFF).random(2)
        hit = _OFFSETS[seed] = (float(r[0] * 97.0), float(r[1] * 89.0))
    return hit


def value_noise(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Smooth value noise in [0, 1] with unit cell size. x, y (M,) float32 -> (M,) float32."""
    xf, yf = np.floor(x), np.floor(y)
    fx, fy = x - xf, y - yf
    m = _TABLE_N - 1
    xi = xf.astype(np.int32)
    yi = yf.astype(np.int32)
    r0 = (xi & m) * _TABLE_N
    xi += 1
    xi &= m
    xi *= _TABLE_N  # now r1
    c0 = yi & m
    yi += 1
    yi &= m  # now c1
    wx = fx * fx
    wx *= 3 - 2 * fx
    wy = fy * fy
    wy *= 3 - 2 * fy
    a = _FLAT.take(r0 + c0)
    b = _FLAT.take(xi + c0)
    c = _FLAT.take(r0 + yi)
    d = _FLAT.take(xi + yi)
    b -= a
    b *= wx
    b += a  # top row
    d -= c
    d *= wx
    d += c  # bottom row
    d -= b
    d *= wy
    d += b
    return d


def cell_hash(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """A random value in [0, 1) per integer cell (i, j)."""
    return _TABLE[
        np.asarray(i, np.int64) & (_TABLE_N - 1), (np.asarray(j, np.int64) * 7 + 3) & (_TABLE_N - 1)
    ]


def fbm(x: np.ndarray, y: np.ndarray, octaves: int = 3) -> np.ndarray:
    """Fractal sum of ``octaves`` value-noise layers, normalised to [0, 1]."""
    out = np.zeros_like(x)
    amp, tot, f = 1.0, 0.0, 1.0
    for _ in range(octaves):
        out += amp * value_noise(x * f + 17.0 * f, y * f)
        tot += amp
        amp *= 0.5
        f *= 2.03
    return out / tot


def _mix(c1, c2, w: np.ndarray) -> np.ndarray:
    c1 = np.asarray(c1, dtype=np.float32)
    c2 = np.asarray(c2, dtype=np.float32)
    return c1[None, :] + (c2 - c1)[None, :] * w[:, None]


def albedo(tex: dict, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Colour (M, 3) float64 in [0, 1] of texture ``tex`` at surface coordinates s, t (M,)."""
    kind = tex["type"]
    ox, oy = _offset(tex.get("seed", 0))
    s = np.asarray(s, dtype=np.float32)
    t = np.asarray(t, dtype=np.float32)
    if kind == "plain":
        sc = tex.get("scale", 0.6)
        w = fbm(s / sc + ox, t / sc + oy, 2) - 0.5
        out = np.asarray(tex["c"], np.float32)[None, :] * (1.0 + tex.get("amp", 0.08) * w[:, None])
    elif kind == "noise":
        sc = tex.get("scale", 0.25)
        w = fbm(s / sc + ox, t / sc + oy, tex.get("octaves", 3))
        k = tex.get("contrast", 2.5)
        w = np.clip((w - 0.5) * k + 0.5, 0.0, 1.0)
        out = _mix(tex["c1"], tex["c2"], w)
    elif kind == "wood":
        out = _wood(tex, s, t, ox, oy)
    elif kind == "tiles":
        out = _tiles(tex, s, t, ox, oy)
    elif kind == "stripes":
        ang = tex.get("angle", 0.0)
        u = s * np.cos(ang) + t * np.sin(ang)
        per = tex.get("period", 0.1)
        w = 0.5 + 0.5 * np.sin(2 * np.pi * u / per + 2.0 * fbm(s * 3 + ox, t * 3 + oy, 2))
        w = np.clip((w - 0.5) * tex.get("contrast", 3.0) + 0.5, 0.0, 1.0)
        out = _mix(tex["c1"], tex["c2"], w)
    elif kind == "checker":
        sz = tex.get("size", 0.2)
        w = ((np.floor(s / sz) + np.floor(t / sz)) % 2).astype(np.float32)
        out = _mix(tex["c1"], tex["c2"], w)
        out *= (0.93 + 0.14 * fbm(s * 4 + ox, t * 4 + oy, 2))[:, None]
    elif kind == "speckle":
        sc = tex.get("scale", 0.3)
        base = fbm(s / sc + ox, t / sc + oy, 3)
        out = _mix(tex["c1"], tex["c2"], base)
        dots = value_noise(s / tex.get("dot", 0.03) + ox * 3, t / tex.get("dot", 0.03) + oy * 3)
        m = dots > tex.get("threshold", 0.82)
        out[m] = np.asarray(tex["c3"], np.float32)
    elif kind == "poster":
        out = _poster(tex, s, t, ox, oy)
    else:
        raise ValueError(f"unknown texture type {kind!r}")
    return np.clip(out, 0.0, 1.0)


def _wood(tex: dict, s, t, ox, oy) -> np.ndarray:
    """Planks along s (or t if ``along`` == "t"), grain lines distorted by noise, dark gaps."""
    u, w = (t, s) if tex.get("along", "s") == "t" else (s, t)
    plank = tex.get("plank", 0.18)
    pid = np.floor(w / plank)
    pl = cell_hash(pid.astype(np.int64), np.full(pid.shape, 11))
    grain = tex.get("grain", 35.0)
    warp = fbm(u * 1.3 + ox + pl * 50, w * 6.0 + oy, 3)
    rings = np.abs(np.sin(np.pi * (grain * (w + 0.08 * warp) + pl * 13.0)))
    r = rings**4
    tint = 0.85 + 0.3 * pl
    out = _mix(tex["c1"], tex["c2"], 0.65 * r + 0.35 * value_noise(u * 40 + ox, w * 3 + oy)) * tint[:, None]
    # plank ends: planks are cut every `length` metres with a per-plank offset
    length = tex.get("length", 1.2)
    ue = (u / length + pl * 3.7) % 1.0
    wf = (w / plank) % 1.0
    gap = tex.get("gap", 0.04)
    edge = (wf < gap) | (ue * length < 0.006)
    out[edge] *= 0.45
    return out


def _tiles(tex: dict, s, t, ox, oy) -> np.ndarray:
    sz = tex.get("size", 0.3)
    grout = tex.get("grout", 0.008)
    i = np.floor(s / sz)
    j = np.floor(t / sz)
    h = cell_hash(i.astype(np.int64), j.astype(np.int64))
    if tex.get("checker", False):
        w = ((i + j) % 2).astype(np.float32) * 0.8 + 0.2 * h
    else:
        w = h
    out = _mix(tex["c1"], tex["c2"], w)
    out *= (0.92 + 0.16 * fbm(s * 5 + ox, t * 5 + oy, 2))[:, None]
    fs, ft = s - i * sz, t - j * sz
    m = (fs < grout) | (ft < grout)
    out[m] = np.asarray(tex.get("cg", [0.75, 0.75, 0.72]), np.float32)
    return out


def _poster(tex: dict, s, t, ox, oy) -> np.ndarray:
    """A framed picture of half-size ``half`` = [hw, hh] centred at s = t = 0."""
    hw, hh = tex["half"]
    out = _mix(tex["bg"], tex.get("bg2", tex["bg"]), np.clip((t + hh) / (2 * hh), 0, 1))
    out *= (0.94 + 0.12 * fbm(s * 8 + ox, t * 8 + oy, 2))[:, None]
    x = (s + hw) / (2 * hw)  # 0..1 across the picture
    y = (t + hh) / (2 * hh)
    for sh in tex.get("shapes", []):
        c = np.asarray(sh["c"], np.float32)
        if sh["kind"] == "disc":
            m = ((x - sh["x"]) * hw) ** 2 + ((y - sh["y"]) * hh) ** 2 < (sh["r"] * min(hw, hh)) ** 2
        elif sh["kind"] == "rect":
            m = (np.abs(x - sh["x"]) < sh["w"] / 2) & (np.abs(y - sh["y"]) < sh["h"] / 2)
        elif sh["kind"] == "band":
            m = np.abs(np.sin(np.pi * (x * sh["fx"] + y * sh["fy"]))) < sh["w"]
        else:
            continue
        out[m] = c
    fr = tex.get("frame", 0.03)
    border = (np.abs(s) > hw - fr) | (np.abs(t) > hh - fr)
    out[border] = np.asarray(tex.get("cf", [0.1, 0.08, 0.06]), np.float32)
    return out


# ---------------------------------------------------------------------------------------------
# Compiled evaluation (Numba). ``pack_textures`` turns texture dicts into tables;
# ``shade_grouped`` evaluates them per point, following the NumPy code above operation by
# operation: the same float32 operations in the same order (float64 where the NumPy code
# promotes, as in ``stripes``), Python-float parameters rounded to float32 where NumPy rounds
# them. Results can differ from NumPy's in the last bit where NumPy's own SIMD sin/pow differ
# from libm's. The NumPy functions stay the readable reference the tests compare against.

CODES = {"plain": 0, "noise": 1, "wood": 2, "tiles": 3, "stripes": 4, "checker": 5, "speckle": 6,
         "poster": 7}
SHAPE_CODES = {"disc": 0, "rect": 1, "band": 2}
N_PARAM = 24
MAX_OCTAVES = 8


def _octave_tables() -> np.ndarray:
    """(4, MAX_OCTAVES + 1) float32: rows frequency, x shift, amplitude per octave, and the
    normaliser (sum of amplitudes) per octave count, as :func:`fbm` computes them in Python floats."""
    out = np.zeros((4, MAX_OCTAVES + 1), np.float32)
    amp, tot, f = 1.0, 0.0, 1.0
    for i in range(MAX_OCTAVES):
        out[0, i], out[1, i], out[2, i] = f, 17.0 * f, amp
        tot += amp
        out[3, i + 1] = tot
        amp *= 0.5
        f *= 2.03
    return out


OCTAVES = _octave_tables()


def _rgb(c) -> list[float]:
    return [float(x) for x in c]


def _params(tex: dict) -> tuple[list[float], list[list[float]]]:
    """Parameter row (Python floats, in the order the ``_k_*`` kernels read them) and shape rows."""
    kind = tex["type"]
    ox, oy = _offset(tex.get("seed", 0))
    p = [ox, oy]
    shapes: list[list[float]] = []
    if kind == "plain":
        p += [tex.get("scale", 0.6), tex.get("amp", 0.08), *_rgb(tex["c"])]
    elif kind == "noise":
        oct_ = int(tex.get("octaves", 3))
        if not 1 <= oct_ <= MAX_OCTAVES:
            raise ValueError(f"noise octaves {oct_} outside 1..{MAX_OCTAVES}")
        p += [tex.get("scale", 0.25), oct_, tex.get("contrast", 2.5), *_rgb(tex["c1"]), *_rgb(tex["c2"])]
    elif kind == "wood":
        p += [1.0 if tex.get("along", "s") == "t" else 0.0, tex.get("plank", 0.18), tex.get("grain", 35.0),
              tex.get("length", 1.2), tex.get("gap", 0.04), *_rgb(tex["c1"]), *_rgb(tex["c2"])]
    elif kind == "tiles":
        p += [tex.get("size", 0.3), tex.get("grout", 0.008), 1.0 if tex.get("checker", False) else 0.0,
              *_rgb(tex["c1"]), *_rgb(tex["c2"]), *_rgb(tex.get("cg", [0.75, 0.75, 0.72]))]
    elif kind == "stripes":
        ang = tex.get("angle", 0.0)
        p += [float(np.cos(ang)), float(np.sin(ang)), tex.get("period", 0.1), tex.get("contrast", 3.0),
              *_rgb(tex["c1"]), *_rgb(tex["c2"])]
    elif kind == "checker":
        p += [tex.get("size", 0.2), *_rgb(tex["c1"]), *_rgb(tex["c2"])]
    elif kind == "speckle":
        dot = tex.get("dot", 0.03)
        p += [tex.get("scale", 0.3), dot, tex.get("threshold", 0.82), ox * 3, oy * 3, *_rgb(tex["c1"]),
              *_rgb(tex["c2"]), *_rgb(tex["c3"])]
    elif kind == "poster":
        hw, hh = (float(x) for x in tex["half"])
        fr = tex.get("frame", 0.03)
        p += [hw, hh, 2 * hw, 2 * hh, hw - fr, hh - fr, *_rgb(tex["bg"]), *_rgb(tex.get("bg2", tex["bg"])),
              *_rgb(tex.get("cf", [0.1, 0.08, 0.06]))]
        for sh in tex.get("shapes", []):
            code = SHAPE_CODES.get(sh["kind"])
            if code is None:
                continue  # the NumPy code skips unknown shapes too
            if code == 0:
                geo = [sh["x"], sh["y"], (sh["r"] * min(hw, hh)) ** 2, 0.0]
            elif code == 1:
                geo = [sh["x"], sh["y"], sh["w"] / 2, sh["h"] / 2]
            else:
                geo = [sh["fx"], sh["fy"], sh["w"], 0.0]
            shapes.append([float(code), *_rgb(sh["c"]), *(float(g) for g in geo)])
    else:
        raise ValueError(f"unknown texture type {kind!r}")
    return [float(x) for x in p], shapes


def pack_textures(texs: list[dict]) -> tuple:
    """Tables for :func:`shade_grouped` of textures ``texs`` (S of them): code (S,) int32, params
    (S, N_PARAM) float64, shapes (S, K, 8) float64, shape count (S,) int32, noise table (256*256,)
    float32."""
    rows = [_params(t) for t in texs]
    k = max([len(sh) for _, sh in rows] + [1])
    code = np.array([CODES[t["type"]] for t in texs], np.int32)
    par = np.zeros((len(texs), N_PARAM))
    shp = np.zeros((len(texs), k, 8))
    nshp = np.zeros(len(texs), np.int32)
    for i, (p, sh) in enumerate(rows):
        par[i, : len(p)] = p
        if sh:
            shp[i, : len(sh)] = sh
        nshp[i] = len(sh)
    return code, par, shp, nshp, _FLAT


_F = np.float32
_M = np.int32(_TABLE_N - 1)


@njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _vnoise(table, x, y):
    """:func:`value_noise` at one point (x, y float32)."""
    xf = np.floor(x)
    yf = np.floor(y)
    fx = x - xf
    fy = y - yf
    xi = np.int32(xf)
    yi = np.int32(yf)
    r0 = (xi & _M) * np.int32(_TABLE_N)
    r1 = ((xi + np.int32(1)) & _M) * np.int32(_TABLE_N)
    c0 = yi & _M
    c1 = (yi + np.int32(1)) & _M
    wx = fx * fx
    wx = wx * (_F(3.0) - _F(2.0) * fx)
    wy = fy * fy
    wy = wy * (_F(3.0) - _F(2.0) * fy)
    a = table[r0 + c0]
    b = table[r1 + c0]
    c = table[r0 + c1]
    d = table[r1 + c1]
    top = (b - a) * wx + a
    bot = (d - c) * wx + c
    return (bot - top) * wy + top


@njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _fbm(table, x, y, n):
    """:func:`fbm` at one point (x, y float32, n octaves)."""
    out = _F(0.0)
    for i in range(n):
        f = OCTAVES[0, i]  # a global: frozen into the compiled code as a constant
        out += OCTAVES[2, i] * _vnoise(table, x * f + OCTAVES[1, i], y * f)
    return out / OCTAVES[3, n]


@njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _hash(table, i, j):
    """:func:`cell_hash` of integer cells i, j (int64)."""
    m = np.int64(_TABLE_N - 1)
    return table[(i & m) * _TABLE_N + ((j * np.int64(7) + np.int64(3)) & m)]


@njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _mod(a, b):
    """NumPy's float32 ``a % b`` (floored modulo from the exact fmod, as npy_divmodf)."""
    m = np.fmod(a, b)
    if m != _F(0.0) and (m < _F(0.0)) != (b < _F(0.0)):
        m = m + b
    return m


@njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _frac(a):
    """NumPy's float32 ``a % 1.0``: fmod(a, 1) is a - trunc(a) exactly, and for a < 0 NumPy adds 1
    with one rounding; a - floor(a) is the same exact value rounded once (and +0 for integers)."""
    return a - np.floor(a)


@njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _clip01(x):
    return min(max(x, _F(0.0)), _F(1.0))


_JIT = {"nogil": True, "cache": True, "error_model": "numpy"}
# One small function per texture type, each called from a loop of its own in shade_grouped (where
# LLVM inlines it). A single per-point function holding every type compiled to much slower code:
# it was not inlined, and each call passed the tables as exploded array structs.


@njit(**_JIT)
def _k_plain(par, k, table, s, t):
    ox, oy, sc = _F(par[k, 0]), _F(par[k, 1]), _F(par[k, 2])
    w = _fbm(table, s / sc + ox, t / sc + oy, 2) - _F(0.5)
    m = _F(1.0) + _F(par[k, 3]) * w
    return _F(par[k, 4]) * m, _F(par[k, 5]) * m, _F(par[k, 6]) * m


@njit(**_JIT)
def _mix3(par, k, i, w):
    """c1 + (c2 - c1) * w with c1 = par[k, i:i+3], c2 = par[k, i+3:i+6] in float32 (``_mix``)."""
    r = _F(par[k, i]) + (_F(par[k, i + 3]) - _F(par[k, i])) * w
    g = _F(par[k, i + 1]) + (_F(par[k, i + 4]) - _F(par[k, i + 1])) * w
    b = _F(par[k, i + 2]) + (_F(par[k, i + 5]) - _F(par[k, i + 2])) * w
    return r, g, b


@njit(**_JIT)
def _k_noise(par, k, table, s, t):
    ox, oy, sc = _F(par[k, 0]), _F(par[k, 1]), _F(par[k, 2])
    w = _fbm(table, s / sc + ox, t / sc + oy, int(par[k, 3]))
    w = _clip01((w - _F(0.5)) * _F(par[k, 4]) + _F(0.5))
    return _mix3(par, k, 5, w)


@njit(**_JIT)
def _k_wood(par, k, table, s, t):
    ox, oy = _F(par[k, 0]), _F(par[k, 1])
    if par[k, 2] != 0.0:
        u, w = t, s
    else:
        u, w = s, t
    plank = _F(par[k, 3])
    pid = np.floor(w / plank)
    pl = _hash(table, np.int64(pid), np.int64(11))
    warp = _fbm(table, u * _F(1.3) + ox + pl * _F(50.0), w * _F(6.0) + oy, 3)
    rings = np.abs(np.sin(_F(np.pi) * (_F(par[k, 4]) * (w + _F(0.08) * warp) + pl * _F(13.0))))
    r2 = np.float64(rings) * np.float64(rings)  # exact
    rr = _F(r2 * r2)  # rings ** 4 rounded as powf rounds it but for rare last-bit cases
    tint = _F(0.85) + _F(0.3) * pl
    mw = _F(0.65) * rr + _F(0.35) * _vnoise(table, u * _F(40.0) + ox, w * _F(3.0) + oy)
    r, g, b = _mix3(par, k, 7, mw)
    r, g, b = r * tint, g * tint, b * tint
    length = _F(par[k, 5])
    ue = _frac(u / length + pl * _F(3.7))
    wf = _frac(w / plank)
    if wf < _F(par[k, 6]) or ue * length < _F(0.006):
        r, g, b = r * _F(0.45), g * _F(0.45), b * _F(0.45)
    return r, g, b


@njit(**_JIT)
def _k_tiles(par, k, table, s, t):
    ox, oy, sz = _F(par[k, 0]), _F(par[k, 1]), _F(par[k, 2])
    i = np.floor(s / sz)
    j = np.floor(t / sz)
    h = _hash(table, np.int64(i), np.int64(j))
    if par[k, 4] != 0.0:
        w = _mod(i + j, _F(2.0)) * _F(0.8) + _F(0.2) * h
    else:
        w = h
    m = _F(0.92) + _F(0.16) * _fbm(table, s * _F(5.0) + ox, t * _F(5.0) + oy, 2)
    r, g, b = _mix3(par, k, 5, w)
    grout = _F(par[k, 3])
    if s - i * sz < grout or t - j * sz < grout:
        return _F(par[k, 11]), _F(par[k, 12]), _F(par[k, 13])
    return r * m, g * m, b * m


@njit(**_JIT)
def _k_stripes(par, k, table, s, t):
    """float64 from u on, as in NumPy (np.cos(angle) is a float64 scalar there)."""
    ox, oy = _F(par[k, 0]), _F(par[k, 1])
    u = np.float64(s) * par[k, 2] + np.float64(t) * par[k, 3]
    nz = np.float64(_fbm(table, s * _F(3.0) + ox, t * _F(3.0) + oy, 2))
    w = 0.5 + 0.5 * math.sin(2 * np.pi * u / par[k, 4] + 2.0 * nz)
    w = min(max((w - 0.5) * par[k, 5] + 0.5, 0.0), 1.0)
    r = np.float64(_F(par[k, 6])) + np.float64(_F(par[k, 9]) - _F(par[k, 6])) * w
    g = np.float64(_F(par[k, 7])) + np.float64(_F(par[k, 10]) - _F(par[k, 7])) * w
    b = np.float64(_F(par[k, 8])) + np.float64(_F(par[k, 11]) - _F(par[k, 8])) * w
    return r, g, b


@njit(**_JIT)
def _k_checker(par, k, table, s, t):
    ox, oy, sz = _F(par[k, 0]), _F(par[k, 1]), _F(par[k, 2])
    w = _mod(np.floor(s / sz) + np.floor(t / sz), _F(2.0))
    m = _F(0.93) + _F(0.14) * _fbm(table, s * _F(4.0) + ox, t * _F(4.0) + oy, 2)
    r, g, b = _mix3(par, k, 3, w)
    return r * m, g * m, b * m


@njit(**_JIT)
def _k_speckle(par, k, table, s, t):
    ox, oy, sc, dot = _F(par[k, 0]), _F(par[k, 1]), _F(par[k, 2]), _F(par[k, 3])
    if _vnoise(table, s / dot + _F(par[k, 5]), t / dot + _F(par[k, 6])) > _F(par[k, 4]):
        return _F(par[k, 13]), _F(par[k, 14]), _F(par[k, 15])
    return _mix3(par, k, 7, _fbm(table, s / sc + ox, t / sc + oy, 3))


@njit(**_JIT)
def _k_poster(par, shp, nshp, k, table, s, t):
    ox, oy, hw, hh = _F(par[k, 0]), _F(par[k, 1]), _F(par[k, 2]), _F(par[k, 3])
    if np.abs(s) > _F(par[k, 6]) or np.abs(t) > _F(par[k, 7]):  # the frame is painted last
        return _F(par[k, 14]), _F(par[k, 15]), _F(par[k, 16])
    x = (s + hw) / _F(par[k, 4])
    y = (t + hh) / _F(par[k, 5])
    for q in range(nshp - 1, -1, -1):  # the last shape painted that covers the point wins
        kind = int(shp[k, q, 0])
        if kind == 0:
            dx = (x - _F(shp[k, q, 4])) * hw
            dy = (y - _F(shp[k, q, 5])) * hh
            m = dx * dx + dy * dy < _F(shp[k, q, 6])
        elif kind == 1:
            m = (np.abs(x - _F(shp[k, q, 4])) < _F(shp[k, q, 6])
                 and np.abs(y - _F(shp[k, q, 5])) < _F(shp[k, q, 7]))
        else:
            m = np.abs(np.sin(_F(np.pi) * (x * _F(shp[k, q, 4]) + y * _F(shp[k, q, 5])))) < _F(shp[k, q, 6])
        if m:
            return _F(shp[k, q, 1]), _F(shp[k, q, 2]), _F(shp[k, q, 3])
    yv = _clip01((t + hh) / _F(par[k, 5]))
    m = _F(0.94) + _F(0.12) * _fbm(table, s * _F(8.0) + ox, t * _F(8.0) + oy, 2)
    r, g, b = _mix3(par, k, 8, yv)
    return r * m, g * m, b * m


@njit(**_JIT)
def _finish(r, g, b, sh, col, i):
    """col[i] = clip(albedo * shading) as NumPy rounds it: clip(albedo) in its own precision,
    the product rounded once to float32 (exact float64 product of float32 values)."""
    shd = np.float64(sh)
    col[i, 0] = _clip01(_F(np.float64(_clip01(r)) * shd))
    col[i, 1] = _clip01(_F(np.float64(_clip01(g)) * shd))
    col[i, 2] = _clip01(_F(np.float64(_clip01(b)) * shd))


@njit(**_JIT)
def _finish64(r, g, b, sh, col, i):
    """:func:`_finish` for a float64 albedo (``stripes``): clipped and multiplied in float64."""
    shd = np.float64(sh)
    col[i, 0] = _clip01(_F(min(max(r, 0.0), 1.0) * shd))
    col[i, 1] = _clip01(_F(min(max(g, 0.0), 1.0) * shd))
    col[i, 2] = _clip01(_F(min(max(b, 0.0), 1.0) * shd))


@njit(nogil=True, cache=True, error_model="numpy")
def shade_grouped(slot, s, t, sh, code, par, shp, nshp, table, col):
    """col[i] (float32, 3) = clip(albedo(texture slot[i], s[i], t[i]) * sh[i]) for every i with
    slot[i] >= 0 (others untouched): :func:`albedo` times the shading, as the NumPy code rounds it.
    slot (N,) int64, s, t, sh (N,) float32, col (N, 3) float32; code ... table from
    :func:`pack_textures`. The points are grouped by texture type (a counting sort), then shaded in that
    order."""
    n = len(slot)
    counts = np.zeros(8, np.int64)
    for i in range(n):
        if slot[i] >= 0:
            counts[code[slot[i]]] += 1
    start = np.zeros(9, np.int64)
    for c in range(8):
        start[c + 1] = start[c] + counts[c]
    fill = start[:8].copy()
    order = np.empty(start[8], np.int64)
    for i in range(n):
        if slot[i] >= 0:
            c = code[slot[i]]
            order[fill[c]] = i
            fill[c] += 1
    for q in range(start[8]):  # grouped by type, so the branch below is well predicted
        i = order[q]
        k = slot[i]
        c = code[k]
        if c == 4:  # stripes: a float64 albedo
            rd, gd, bd = _k_stripes(par, k, table, s[i], t[i])
            _finish64(rd, gd, bd, sh[i], col, i)
            continue
        if c == 0:
            r, g, b = _k_plain(par, k, table, s[i], t[i])
        elif c == 1:
            r, g, b = _k_noise(par, k, table, s[i], t[i])
        elif c == 2:
            r, g, b = _k_wood(par, k, table, s[i], t[i])
        elif c == 3:
            r, g, b = _k_tiles(par, k, table, s[i], t[i])
        elif c == 5:
            r, g, b = _k_checker(par, k, table, s[i], t[i])
        elif c == 6:
            r, g, b = _k_speckle(par, k, table, s[i], t[i])
        else:
            r, g, b = _k_poster(par, shp, nshp[k], k, table, s[i], t[i])
        _finish(r, g, b, sh[i], col, i)
