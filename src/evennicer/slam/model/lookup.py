"""Trilinear feature lookup with border clamping, differentiable in grid values and coordinates.

Two backends with the same semantics as ``F.grid_sample(..., mode='bilinear',
padding_mode='border', align_corners=True)`` on a 5-D input:

* ``grid_sample``: PyTorch's sampler on a permuted view of the channel-last grid;
* ``numba``: a single-threaded CPU kernel (forward, backward to the points, backward to the
  grid) wrapped in a ``torch.autograd.Function``. Single-threaded on purpose: on the shared
  2-core machines a 2-thread numba region next to torch's OpenMP pool was 5-10x slower
  (stragglers), and the serial kernel already beats grid_sample. Its gradient w.r.t. the
  points is computed only when asked for, and its gradient w.r.t. the grid only when the grid
  requires grad, so tracking (frozen map, gradient to the pose through the points) pays for the
  point gradient alone.

``backend="auto"`` picks numba for CPU tensors and grid_sample otherwise.
Coordinates are normalised to [-1, 1]: x -> W (nx), y -> H (ny), z -> D (nz).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from numba import njit

BACKENDS = ("auto", "numba", "grid_sample")


def normalise(points: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    """World points (N, 3) -> [-1, 1] per axis over ``bound`` (3, 2)."""
    lo = bound[:, 0].to(points.dtype)
    hi = bound[:, 1].to(points.dtype)
    return 2.0 * (points - lo) / (hi - lo) - 1.0


def resolve_backend(backend: str, device: torch.device | str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"lookup backend: expected one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "numba" if torch.device(device).type == "cpu" else "grid_sample"
    return backend


def trilinear(grid: torch.Tensor, p_nor: torch.Tensor, backend: str = "auto") -> torch.Tensor:
    """Sample a channel-last grid (D, H, W, C) at normalised points (N, 3) [x, y, z] -> (N, C)."""
    backend = resolve_backend(backend, grid.device)
    if backend == "grid_sample":
        return _grid_sample(grid, p_nor)
    if grid.device.type != "cpu" or p_nor.device.type != "cpu":
        raise ValueError("the numba lookup backend needs CPU tensors (use grid_sample on CUDA)")
    return _NumbaTrilinear.apply(grid, p_nor)


def _grid_sample(grid: torch.Tensor, p_nor: torch.Tensor) -> torch.Tensor:
    c = grid.shape[-1]
    vol = grid.permute(3, 0, 1, 2).unsqueeze(0)  # (1, C, D, H, W) view
    g = p_nor.to(grid.dtype).reshape(1, -1, 1, 1, 3)
    out = F.grid_sample(vol, g, mode="bilinear", padding_mode="border", align_corners=True)
    return out.reshape(c, -1).T


# ---------------------------------------------------------------------------------- numba kernel


@njit(inline="always")
def _axis(p, n):
    """Normalised coordinate -> (lower index, fraction, d index / d p). NaN clamps to 0."""
    x = (p + 1.0) * 0.5 * (n - 1)
    scale = 0.5 * (n - 1)
    if not (x > 0.0):  # also catches NaN
        x = 0.0
        scale = 0.0
    elif x >= n - 1:
        x = n - 1.0
        scale = 0.0
    i0 = int(x)
    if i0 > n - 2:
        i0 = n - 2
    return i0, x - i0, scale


@njit(fastmath=True, cache=True)
def _fwd(g, dims, p, out, base, frac, dscale):
    """g (D*H*W*C,) flat channel-last; p (N, 3); out (N, C); saves base (N,), frac/dscale (N, 3)."""
    d, h, w, c = dims[0], dims[1], dims[2], dims[3]
    sx = c
    sy = w * c
    sz = h * w * c
    for n in range(p.shape[0]):
        ix, fx, gx = _axis(p[n, 0], w)
        iy, fy, gy = _axis(p[n, 1], h)
        iz, fz, gz = _axis(p[n, 2], d)
        b = iz * sz + iy * sy + ix * sx
        base[n] = b
        frac[n, 0] = fx
        frac[n, 1] = fy
        frac[n, 2] = fz
        dscale[n, 0] = gx
        dscale[n, 1] = gy
        dscale[n, 2] = gz
        ax, ay, az = 1.0 - fx, 1.0 - fy, 1.0 - fz
        w000 = ax * ay * az
        w100 = fx * ay * az
        w010 = ax * fy * az
        w110 = fx * fy * az
        w001 = ax * ay * fz
        w101 = fx * ay * fz
        w011 = ax * fy * fz
        w111 = fx * fy * fz
        for k in range(c):
            out[n, k] = (w000 * g[b + k] + w100 * g[b + sx + k] + w010 * g[b + sy + k]
                         + w110 * g[b + sx + sy + k] + w001 * g[b + sz + k]
                         + w101 * g[b + sx + sz + k] + w011 * g[b + sy + sz + k]
                         + w111 * g[b + sx + sy + sz + k])


@njit(fastmath=True, cache=True)
def _fwd_jac(g, dims, p, out, base, frac, jac):
    """Forward plus the Jacobian jac (N, C, 3) of every output w.r.t. the normalised point, from
    the same 8 corner loads (so the point backward is a cheap contraction)."""
    d, h, w, c = dims[0], dims[1], dims[2], dims[3]
    sx = c
    sy = w * c
    sz = h * w * c
    for n in range(p.shape[0]):
        ix, fx, gx = _axis(p[n, 0], w)
        iy, fy, gy = _axis(p[n, 1], h)
        iz, fz, gz = _axis(p[n, 2], d)
        b = iz * sz + iy * sy + ix * sx
        base[n] = b
        frac[n, 0] = fx
        frac[n, 1] = fy
        frac[n, 2] = fz
        ay, az = 1.0 - fy, 1.0 - fz
        for k in range(c):
            v000 = g[b + k]
            v100 = g[b + sx + k]
            v010 = g[b + sy + k]
            v110 = g[b + sx + sy + k]
            v001 = g[b + sz + k]
            v101 = g[b + sx + sz + k]
            v011 = g[b + sy + sz + k]
            v111 = g[b + sx + sy + sz + k]
            # interpolate along x, then y, then z
            c00 = v000 + fx * (v100 - v000)
            c10 = v010 + fx * (v110 - v010)
            c01 = v001 + fx * (v101 - v001)
            c11 = v011 + fx * (v111 - v011)
            c0 = c00 + fy * (c10 - c00)
            c1 = c01 + fy * (c11 - c01)
            out[n, k] = c0 + fz * (c1 - c0)
            jac[n, k, 2] = (c1 - c0) * gz
            d0 = ay * (v100 - v000) + fy * (v110 - v010)
            d1 = ay * (v101 - v001) + fy * (v111 - v011)
            jac[n, k, 0] = (az * d0 + fz * d1) * gx
            jac[n, k, 1] = (az * (c10 - c00) + fz * (c11 - c01)) * gy


@njit(fastmath=True, cache=True)
def _contract_jac(go, jac, gp):
    """gp[n] = sum_k go[n, k] * jac[n, k, :]."""
    for n in range(go.shape[0]):
        tx = 0.0
        ty = 0.0
        tz = 0.0
        for k in range(go.shape[1]):
            o = go[n, k]
            tx += o * jac[n, k, 0]
            ty += o * jac[n, k, 1]
            tz += o * jac[n, k, 2]
        gp[n, 0] = tx
        gp[n, 1] = ty
        gp[n, 2] = tz


@njit(fastmath=True, cache=True)
def _bwd_points(g, dims, go, base, frac, dscale, gp):
    h, w, c = dims[1], dims[2], dims[3]
    sx = c
    sy = w * c
    sz = h * w * c
    for n in range(go.shape[0]):
        b = base[n]
        fx, fy, fz = frac[n, 0], frac[n, 1], frac[n, 2]
        ax, ay, az = 1.0 - fx, 1.0 - fy, 1.0 - fz
        tx = 0.0
        ty = 0.0
        tz = 0.0
        for k in range(c):
            v000 = g[b + k]
            v100 = g[b + sx + k]
            v010 = g[b + sy + k]
            v110 = g[b + sx + sy + k]
            v001 = g[b + sz + k]
            v101 = g[b + sx + sz + k]
            v011 = g[b + sy + sz + k]
            v111 = g[b + sx + sy + sz + k]
            o = go[n, k]
            tx += o * (ay * az * (v100 - v000) + fy * az * (v110 - v010)
                       + ay * fz * (v101 - v001) + fy * fz * (v111 - v011))
            ty += o * (ax * az * (v010 - v000) + fx * az * (v110 - v100)
                       + ax * fz * (v011 - v001) + fx * fz * (v111 - v101))
            tz += o * (ax * ay * (v001 - v000) + fx * ay * (v101 - v100)
                       + ax * fy * (v011 - v010) + fx * fy * (v111 - v110))
        gp[n, 0] = tx * dscale[n, 0]
        gp[n, 1] = ty * dscale[n, 1]
        gp[n, 2] = tz * dscale[n, 2]


@njit(fastmath=True, cache=True)
def _bwd_grid(gg, dims, go, base, frac):
    """Scatter-add into gg (flat), points in order (deterministic)."""
    h, w, c = dims[1], dims[2], dims[3]
    sx = c
    sy = w * c
    sz = h * w * c
    for n in range(go.shape[0]):
        b = base[n]
        fx, fy, fz = frac[n, 0], frac[n, 1], frac[n, 2]
        ax, ay, az = 1.0 - fx, 1.0 - fy, 1.0 - fz
        w000 = ax * ay * az
        w100 = fx * ay * az
        w010 = ax * fy * az
        w110 = fx * fy * az
        w001 = ax * ay * fz
        w101 = fx * ay * fz
        w011 = ax * fy * fz
        w111 = fx * fy * fz
        for k in range(c):
            o = go[n, k]
            gg[b + k] += w000 * o
            gg[b + sx + k] += w100 * o
            gg[b + sy + k] += w010 * o
            gg[b + sx + sy + k] += w110 * o
            gg[b + sz + k] += w001 * o
            gg[b + sx + sz + k] += w101 * o
            gg[b + sy + sz + k] += w011 * o
            gg[b + sx + sy + sz + k] += w111 * o


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


class _NumbaTrilinear(torch.autograd.Function):
    @staticmethod
    def forward(ctx, grid: torch.Tensor, p_nor: torch.Tensor) -> torch.Tensor:
        if grid.dim() != 4 or p_nor.dim() != 2 or p_nor.shape[1] != 3:
            raise ValueError(f"trilinear: expected grid (D,H,W,C) and points (N,3), got "
                             f"{tuple(grid.shape)} and {tuple(p_nor.shape)}")
        d, h, w, c = grid.shape
        if min(d, h, w) < 2:
            raise ValueError(f"trilinear: every grid axis needs >= 2 nodes, got {tuple(grid.shape)}")
        dtype = grid.dtype
        g = _np(grid).reshape(-1)
        p = _np(p_nor.to(dtype))
        n = p.shape[0]
        out = np.empty((n, c), dtype=g.dtype)
        base = np.empty(n, dtype=np.int64)
        frac = np.empty((n, 3), dtype=g.dtype)
        dscale = np.empty((n, 3), dtype=g.dtype)
        dims = np.array([d, h, w, c], dtype=np.int64)
        jac = None
        if n and p_nor.requires_grad:
            jac = np.empty((n, c, 3), dtype=g.dtype)
            _fwd_jac(g, dims, p, out, base, frac, jac)
        elif n:
            _fwd(g, dims, p, out, base, frac, dscale)
        ctx.save_for_backward(grid)
        ctx.extra = (dims, base, frac, dscale, jac, p_nor.dtype)
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (grid,) = ctx.saved_tensors
        dims, base, frac, dscale, jac, p_dtype = ctx.extra
        go = _np(grad_out.to(grid.dtype))
        g_grid = g_pts = None
        n = go.shape[0]
        if ctx.needs_input_grad[0]:
            gg = np.zeros(grid.numel(), dtype=go.dtype)
            if n:
                _bwd_grid(gg, dims, go, base, frac)
            g_grid = torch.from_numpy(gg).view(grid.shape)
        if ctx.needs_input_grad[1]:
            gp = np.empty((n, 3), dtype=go.dtype)
            if n and jac is not None:
                _contract_jac(go, jac, gp)
            elif n:
                _bwd_points(_np(grid).reshape(-1), dims, go, base, frac, dscale, gp)
            g_pts = torch.from_numpy(gp).to(p_dtype)
        return g_grid, g_pts
