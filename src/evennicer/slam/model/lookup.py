"""Trilinear feature lookup with border clamping, differentiable in grid values and coordinates.

Two backends with the same semantics as ``F.grid_sample(..., mode='bilinear',
padding_mode='border', align_corners=True)`` on a 5-D input:

* ``grid_sample``: PyTorch's sampler on a permuted view of the channel-last grid;
* ``numba``: a single-threaded CPU kernel (forward, with the point Jacobian when the points
  require grad, and backward to the grid) wrapped in a ``torch.autograd.Function``.
  Single-threaded on purpose: on the shared 2-core machines a 2-thread numba region next to
  torch's OpenMP pool was several times slower (stragglers), and the serial kernel already beats
  grid_sample. The point Jacobian is made only when the points require grad, and the grid
  gradient only when the grid does, so tracking (frozen map, gradient to the pose through the
  points) pays for the point gradient alone.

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


def inside_bound(points: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    """(...,) bool: points (..., 3) strictly inside ``bound`` (3, 2) on every axis."""
    lo = bound[:, 0].to(points.dtype)
    hi = bound[:, 1].to(points.dtype)
    return ((points > lo) & (points < hi)).all(-1)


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


@njit(inline="always")
def _weights(fx, fy, fz):
    """The 8 trilinear corner weights, corners ordered 000, 100, 010, 110, 001, 101, 011, 111 (xyz)."""
    ax, ay, az = 1.0 - fx, 1.0 - fy, 1.0 - fz
    return (ax * ay * az, fx * ay * az, ax * fy * az, fx * fy * az,
            ax * ay * fz, fx * ay * fz, ax * fy * fz, fx * fy * fz)


# The kernels index the grid as rows g (D*H*W, C) and take one row view per corner, so the channel
# loops run over contiguous rows (faster than flat indexing; docs/design.md). Corner rows of node
# b: b, b+1 (x), b+W (y), b+H*W (z).


@njit(fastmath=True, cache=True)
def _fwd(g, dims, p, out, base, frac):
    """g (D*H*W, C) rows; p (N, 3); out (N, C); saves base (N,) and frac (N, 3)."""
    d, h, w = dims[0], dims[1], dims[2]
    sy = w
    sz = h * w
    for n in range(p.shape[0]):
        ix, fx, _ = _axis(p[n, 0], w)
        iy, fy, _ = _axis(p[n, 1], h)
        iz, fz, _ = _axis(p[n, 2], d)
        b = iz * sz + iy * sy + ix
        base[n] = b
        frac[n, 0] = fx
        frac[n, 1] = fy
        frac[n, 2] = fz
        w0, w1, w2, w3, w4, w5, w6, w7 = _weights(fx, fy, fz)
        r0, r1, r2, r3 = g[b], g[b + 1], g[b + sy], g[b + 1 + sy]
        r4, r5, r6, r7 = g[b + sz], g[b + 1 + sz], g[b + sy + sz], g[b + 1 + sy + sz]
        o = out[n]
        for k in range(o.shape[0]):
            o[k] = (w0 * r0[k] + w1 * r1[k] + w2 * r2[k] + w3 * r3[k]
                    + w4 * r4[k] + w5 * r5[k] + w6 * r6[k] + w7 * r7[k])


@njit(fastmath=True, cache=True)
def _fwd_jac(g, dims, p, out, base, frac, jac):
    """Forward plus the Jacobian jac (N, 3, C) of every output w.r.t. the normalised point, from
    the same 8 corner loads (so the point backward is a cheap contraction)."""
    d, h, w = dims[0], dims[1], dims[2]
    sy = w
    sz = h * w
    for n in range(p.shape[0]):
        ix, fx, gx = _axis(p[n, 0], w)
        iy, fy, gy = _axis(p[n, 1], h)
        iz, fz, gz = _axis(p[n, 2], d)
        b = iz * sz + iy * sy + ix
        base[n] = b
        frac[n, 0] = fx
        frac[n, 1] = fy
        frac[n, 2] = fz
        ay, az = 1.0 - fy, 1.0 - fz
        r0, r1, r2, r3 = g[b], g[b + 1], g[b + sy], g[b + 1 + sy]
        r4, r5, r6, r7 = g[b + sz], g[b + 1 + sz], g[b + sy + sz], g[b + 1 + sy + sz]
        o = out[n]
        jx, jy, jz = jac[n, 0], jac[n, 1], jac[n, 2]
        for k in range(o.shape[0]):
            v000, v100, v010, v110 = r0[k], r1[k], r2[k], r3[k]
            v001, v101, v011, v111 = r4[k], r5[k], r6[k], r7[k]
            # interpolate along x, then y, then z
            c00 = v000 + fx * (v100 - v000)
            c10 = v010 + fx * (v110 - v010)
            c01 = v001 + fx * (v101 - v001)
            c11 = v011 + fx * (v111 - v011)
            c0 = c00 + fy * (c10 - c00)
            c1 = c01 + fy * (c11 - c01)
            o[k] = c0 + fz * (c1 - c0)
            jz[k] = (c1 - c0) * gz
            d0 = ay * (v100 - v000) + fy * (v110 - v010)
            d1 = ay * (v101 - v001) + fy * (v111 - v011)
            jx[k] = (az * d0 + fz * d1) * gx
            jy[k] = (az * (c10 - c00) + fz * (c11 - c01)) * gy


@njit(fastmath=True, cache=True)
def _contract_jac(go, jac, gp):
    """gp[n, a] = sum_k go[n, k] * jac[n, a, k]."""
    for n in range(go.shape[0]):
        o = go[n]
        for a in range(3):
            j = jac[n, a]
            t = 0.0
            for k in range(o.shape[0]):
                t += o[k] * j[k]
            gp[n, a] = t


@njit(fastmath=True, cache=True)
def _bwd_grid(gg, dims, go, base, frac):
    """Scatter-add into gg (D*H*W, C) rows, points in order (deterministic)."""
    h, w = dims[1], dims[2]
    sy = w
    sz = h * w
    for n in range(go.shape[0]):
        b = base[n]
        w0, w1, w2, w3, w4, w5, w6, w7 = _weights(frac[n, 0], frac[n, 1], frac[n, 2])
        r0, r1, r2, r3 = gg[b], gg[b + 1], gg[b + sy], gg[b + 1 + sy]
        r4, r5, r6, r7 = gg[b + sz], gg[b + 1 + sz], gg[b + sy + sz], gg[b + 1 + sy + sz]
        o = go[n]
        for k in range(o.shape[0]):
            ok = o[k]
            r0[k] += w0 * ok
            r1[k] += w1 * ok
            r2[k] += w2 * ok
            r3[k] += w3 * ok
            r4[k] += w4 * ok
            r5[k] += w5 * ok
            r6[k] += w6 * ok
            r7[k] += w7 * ok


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
        g = _np(grid).reshape(-1, c)
        p = _np(p_nor.to(grid.dtype))
        n = p.shape[0]
        out = np.empty((n, c), dtype=g.dtype)
        base = np.empty(n, dtype=np.int64)
        frac = np.empty((n, 3), dtype=g.dtype)
        dims = np.array([d, h, w, c], dtype=np.int64)
        # the point Jacobian is made in the forward, from the same corner loads, whenever the
        # points require grad (the backward to the points is then a contraction)
        jac = np.empty((n, 3, c), dtype=g.dtype) if p_nor.requires_grad else None
        if n and jac is not None:
            _fwd_jac(g, dims, p, out, base, frac, jac)
        elif n:
            _fwd(g, dims, p, out, base, frac)
        ctx.save_for_backward(grid)
        ctx.extra = (dims, base, frac, jac, p_nor.dtype)
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (grid,) = ctx.saved_tensors
        dims, base, frac, jac, p_dtype = ctx.extra
        go = _np(grad_out.to(grid.dtype))
        g_grid = g_pts = None
        n = go.shape[0]
        if ctx.needs_input_grad[0]:
            gg = np.zeros((grid.numel() // dims[3], dims[3]), dtype=go.dtype)
            if n:
                _bwd_grid(gg, dims, go, base, frac)
            g_grid = torch.from_numpy(gg).view(grid.shape)
        if ctx.needs_input_grad[1]:  # then the points required grad, so jac exists
            gp = np.empty((n, 3), dtype=go.dtype)
            if n:
                _contract_jac(go, jac, gp)
            g_pts = torch.from_numpy(gp).to(p_dtype)
        return g_grid, g_pts
