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

import numpy as np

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
