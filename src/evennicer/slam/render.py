"""Volume renderer for occupancy fields (NICE-SLAM's): ray samples, compositing, images.

Rays come from :func:`evennicer.geometry.camera_rays` (OpenCV, camera z = 1), so the ray
parameter ``z`` is z-depth and compares directly with depth maps. Everything runs in the dtype
of the rays: float32 in the pipeline (float64 only in gradient checks).
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint

from ..config.schema import RenderingConfig
from ..geometry import PinholeCamera, camera_rays, scaled_size
from .model.lookup import inside_bound

NEAR_NO_DEPTH = 0.01  # m, near plane of rays without a depth
EXIT_PAD = 0.01  # m added to the box exit distance (NICE-SLAM)
ZERO_DEPTH_LO = 0.001  # m, surface samples of d = 0 rays span [0.001, max d]
BACKSTOP_RAW = 100.0  # occupancy of the samples past a ray's exit from the bound (alpha 1)


class SceneField(Protocol):
    """What the renderer and the tracker read of a scene: ``slam.model.SceneModel``, or the
    tests' analytic stand-in. ``query(points (N, 3), stage, grids=, autocast_bf16=, screen=)`` ->
    raw occupancy (N,), colour (N, 3); ``bound`` (3, 2); ``grids["middle"]`` gives the working
    dtype; ``frozen()``: a context in which no parameter takes a gradient (the tracker's map)."""

    bound: torch.Tensor
    grids: dict

    @property
    def device(self) -> torch.device: ...

    def query(self, points: torch.Tensor, stage: str = "color", grids: dict | None = None,
              autocast_bf16: bool = False,
              screen: float | None = None) -> tuple[torch.Tensor, torch.Tensor]: ...

    def frozen(self) -> AbstractContextManager: ...


@dataclass
class RenderOut:
    """depth (N,), rgb (N, 3), depth_var (N,); per sample (None for full images): weights (N, S),
    z (N, S), raw (N, S) occupancy logits (alpha = sigmoid(10 raw)); ``pruned``: the pruning
    pass's result when there was one (for ``render_rays(..., pruned=...)``)."""

    depth: torch.Tensor
    rgb: torch.Tensor
    depth_var: torch.Tensor
    weights: torch.Tensor | None = None
    z: torch.Tensor | None = None
    raw: torch.Tensor | None = None
    pruned: Pruned | None = None


@dataclass
class Pruned:
    """A pruning pass of ``render_rays``: idx (K,) the kept samples (flat indices into N x S) and
    raw0 (N * S,) the gradient-free occupancy of every sample."""

    idx: torch.Tensor
    raw0: torch.Tensor


def ray_box_exit(rays_o: torch.Tensor, rays_d: torch.Tensor, bound: torch.Tensor,
                 pad: float = EXIT_PAD) -> torch.Tensor:
    """Distance (N,) along each ray (o (N,3), d (N,3)) to where it leaves the box ``bound`` (3, 2),
    plus ``pad``: min over axes of max over {lo, hi} of (b - o) / d. Axes with d == 0 do not limit."""
    b = bound.to(rays_o.dtype)
    d = torch.where(rays_d.abs() < 1e-12, torch.full_like(rays_d, 1e-12), rays_d)
    t_lo = (b[:, 0] - rays_o) / d
    t_hi = (b[:, 1] - rays_o) / d
    return torch.maximum(t_lo, t_hi).amin(-1) + pad


def sample_depths(far_bb: torch.Tensor, depth: torch.Tensor | None, cfg: RenderingConfig,
                  depth_max: float | torch.Tensor | None = None,
                  generator: torch.Generator | None = None) -> torch.Tensor:
    """Sorted ray parameters z (N, S).

    far_bb (N,): box exit distance. depth (N,) or None (then 0.01 m to the box exit, uniform only).
    With depth: ``n_samples`` uniform from near_factor * d to min(far_bb, far_factor * max d) and
    ``n_surface`` in [(1 - h) d, (1 + h) d]; rays with d = 0 get their surface samples in
    [0.001, max d]. ``depth_max`` replaces the batch maximum (so image chunks agree).
    ``cfg.perturb`` adds stratified jitter (needs ``generator`` for reproducibility).
    """
    n = far_bb.shape[0]
    dev, dt = far_bb.device, far_bb.dtype
    t = torch.linspace(0.0, 1.0, cfg.n_samples, device=dev, dtype=dt)
    if depth is None:
        near = torch.full((n,), NEAR_NO_DEPTH, device=dev, dtype=dt)
        far = far_bb
    else:
        depth = depth.to(dt)
        dmax = depth.max() if depth_max is None else torch.as_tensor(depth_max, device=dev, dtype=dt)
        dmax = torch.clamp(dmax, min=0.0) if n else dmax
        near = cfg.near_factor * depth
        far = torch.minimum(far_bb.clamp(min=0.0), cfg.far_factor * dmax)
    if cfg.perturb and cfg.n_samples > 1:
        step = 1.0 / (cfg.n_samples - 1)
        jitter = torch.rand((n, cfg.n_samples), generator=generator, device=dev, dtype=dt)
        tt = (t + (jitter - 0.5) * step).clamp(0.0, 1.0)
    else:
        tt = t.expand(n, -1)
    z = near[:, None] * (1.0 - tt) + far[:, None] * tt
    if depth is not None and cfg.n_surface > 0:
        s = torch.linspace(0.0, 1.0, cfg.n_surface, device=dev, dtype=dt)
        h = cfg.surface_halfwidth
        lo = torch.where(depth > 0, (1.0 - h) * depth, torch.full_like(depth, ZERO_DEPTH_LO))
        hi = torch.where(depth > 0, (1.0 + h) * depth, dmax.expand_as(depth))
        zs = lo[:, None] * (1.0 - s) + hi[:, None] * s
        z = torch.cat([z, zs], -1)
        z, _ = torch.sort(z, -1)
    return z


def alpha_transmittance(raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """alpha = sigmoid(10 raw) and the exclusive transmittance prod_{j<i} (1 - alpha_j + 1e-10),
    both (N, S), of raw occupancies (N, S)."""
    alpha = torch.sigmoid(10.0 * raw)
    trans = torch.cumprod(1.0 - alpha + 1e-10, -1)
    return alpha, torch.cat([torch.ones_like(trans[:, :1]), trans[:, :-1]], -1)


def composite(raw: torch.Tensor, rgb: torch.Tensor, z: torch.Tensor) -> RenderOut:
    """Occupancy compositing (NICE-SLAM's). raw (N, S), rgb (N, S, 3), z (N, S).

    alpha = sigmoid(10 raw); w_i = alpha_i prod_{j<i} (1 - alpha_j + 1e-10) (exclusive);
    depth = sum w z, colour = sum w rgb (no sigmoid), variance = sum w (z - depth)^2.
    """
    alpha, trans = alpha_transmittance(raw)
    w = alpha * trans
    depth = (w * z).sum(-1)
    color = (w[..., None] * rgb).sum(-2)
    var = (w * (z - depth[:, None]) ** 2).sum(-1)
    return RenderOut(depth=depth, rgb=color, depth_var=var, weights=w, z=z, raw=raw)


def render_rays(model: SceneField, rays_o: torch.Tensor, rays_d: torch.Tensor, depth: torch.Tensor | None,
                cfg: RenderingConfig, stage: str = "color", grids: dict | None = None,
                depth_max: float | torch.Tensor | None = None,
                generator: torch.Generator | None = None, prune: float = 0.0,
                pruned: Pruned | None = None) -> RenderOut:
    """Render rays o (N, 3), d (N, 3) with the scene ``model`` (``query(points, stage, grids=,
    autocast_bf16=, screen=)``, as ``SceneModel.query``).

    depth (N,) metres or None (no surface samples). The samples z are pose-independent (computed
    from detached rays), so the pose gradient flows only through ``p = o + z d``. Samples past a
    ray's exit from the bound are opaque (:func:`backstop`).

    ``prune`` > 0 (the tracker, map frozen): a gradient-free pass of the occupancy decoders first,
    then the full, differentiable query only at samples that can carry a gradient: transmittance
    T > prune and either alpha (1 - alpha) > prune (the occupancy still responds to the point) or
    weight > prune. The other samples keep their no-grad occupancy and zero colour; their
    contribution to the outputs and gradients is below ``prune`` (see :func:`prune_mask`).
    That pass runs the fine stage screened by ``cfg.prune_screen`` (``model.query(...,
    screen=)``: the fine residual only where the middle occupancy can matter).
    ``pruned`` (with ``prune`` > 0): an earlier pruning pass of the same rays' samples (its
    ``RenderOut.pruned``), used instead of a new one: the kept set and the other samples'
    occupancy come from the pose it ran at (exact there, an approximation at poses near it).
    Returns depth (N,), rgb (N, 3), depth_var (N,), weights (N, S), raw (N, S), pruned.
    """
    with torch.no_grad():
        far_bb = ray_box_exit(rays_o.detach(), rays_d.detach(), model.bound)
        z = sample_depths(far_bb, None if depth is None else depth.detach(), cfg, depth_max, generator)
    n, s = z.shape
    pts = rays_o[:, None, :] + rays_d[:, None, :] * z[..., None]
    flat = pts.reshape(-1, 3)
    past = past_exit(inside_bound(flat.detach(), model.bound).reshape(n, s))
    if prune <= 0 or not flat.requires_grad or stage == "coarse":
        raw, rgb = model.query(flat, stage, grids=grids, autocast_bf16=cfg.autocast_bf16)
        return composite(backstop(raw.reshape(n, s), past), rgb.reshape(n, s, 3), z)
    if pruned is not None and pruned.raw0.shape[0] != n * s:
        raise ValueError(f"pruned: a pass of {pruned.raw0.shape[0]} samples, these rays have {n * s}")
    if pruned is None:
        with torch.no_grad():
            geo = "fine" if stage == "color" else stage
            raw0, _ = model.query(flat.detach(), geo, grids=grids, autocast_bf16=cfg.autocast_bf16,
                                  screen=cfg.prune_screen if geo == "fine" else None)
            raw0 = backstop(raw0.reshape(n, s), past).reshape(-1)
            idx = prune_mask(raw0.reshape(n, s), prune).reshape(-1).nonzero().squeeze(1)
        pruned = Pruned(idx, raw0)
    idx = pruned.idx
    raw_k, rgb_k = model.query(flat[idx], stage, grids=grids, autocast_bf16=cfg.autocast_bf16)
    raw = backstop(pruned.raw0.index_put((idx,), raw_k).reshape(n, s), past)
    rgb = flat.new_zeros(n * s, 3).index_put((idx,), rgb_k)
    out = composite(raw, rgb.reshape(n, s, 3), z)
    out.pruned = pruned
    return out


def past_exit(inside: torch.Tensor) -> torch.Tensor:
    """(N, S) bool: the samples outside the bound that come after an inside sample of their ray,
    of ``inside`` (N, S) bool per sample (samples in ray order)."""
    entered = torch.cummax(inside.to(torch.uint8), -1).values.bool()
    return entered & ~inside


def backstop(raw: torch.Tensor, past: torch.Tensor) -> torch.Tensor:
    """raw (N, S) with the samples ``past`` (N, S) a ray's exit from the bound set opaque
    (``BACKSTOP_RAW``): a ray that crossed the bound ends at its far wall. Space before a ray
    enters the bound stays empty (the model's ``OUTSIDE_RAW``), so a camera outside the bound
    sees through to it. Unmapped parts of the bound render a surface at the bound instead of
    nothing (weight 0, black), as they did when all of the outside was solid (docs/design.md)."""
    return torch.where(past, raw.new_full((), BACKSTOP_RAW), raw)


def prune_mask(raw: torch.Tensor, eps: float) -> torch.Tensor:
    """(N, S) bool: the samples of raw (N, S) whose gradient matters. With alpha = sigmoid(10 raw)
    and exclusive transmittance T, a sample influences the composite through d alpha / d raw =
    10 alpha (1 - alpha) (scaled by at most T) and through its colour weight alpha T; keep it
    when T > eps and (alpha (1 - alpha) > eps or alpha T > eps)."""
    a, t = alpha_transmittance(raw)
    return (t > eps) & ((a * (1.0 - a) > eps) | (a * t > eps))


def image_pixels(camera: PinholeCamera, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Pixel centres of an image rendered at ``scale``: u, v (h*w,) float64 and (h, w),
    with (h, w) = ``geometry.scaled_size`` and ``PinholeCamera.pixel_grid`` (integer pixels at s = 1)."""
    h, w = scaled_size(camera.height, camera.width, scale)
    u, v = camera.pixel_grid(h, w)
    return u.reshape(-1), v.reshape(-1), h, w


def _depth_at(depth: torch.Tensor, camera: PinholeCamera, u: np.ndarray, v: np.ndarray,
              h: int, w: int) -> torch.Tensor:
    """Depth per rendered pixel: a (h, w) map is used as is; a full (H, W) map is read at the
    nearest pixel to each centre (no blending of depths across edges)."""
    if tuple(depth.shape) == (h, w):
        return depth.reshape(-1)
    if tuple(depth.shape) != (camera.height, camera.width):
        raise ValueError(f"depth: expected ({h}, {w}) or ({camera.height}, {camera.width}), "
                         f"got {tuple(depth.shape)}")
    iu = torch.as_tensor(np.clip(np.rint(u), 0, camera.width - 1).astype(np.int64), device=depth.device)
    iv = torch.as_tensor(np.clip(np.rint(v), 0, camera.height - 1).astype(np.int64), device=depth.device)
    return depth[iv, iu]


def render_image(model: SceneField, camera: PinholeCamera, c2w: torch.Tensor | np.ndarray,
                 cfg: RenderingConfig, depth: torch.Tensor | np.ndarray | None = None,
                 scale: float = 1.0, grad: bool = False, stage: str = "color",
                 grids: dict | None = None, prune: float = 0.0) -> RenderOut:
    """Render a whole image at ``scale`` in chunks of ``cfg.ray_batch`` rays.

    c2w (4, 4) (differentiable when ``grad``); depth (H, W) or (h, w) metres or None.
    Returns depth (h, w), rgb (h, w, 3), depth_var (h, w); weights None.
    With ``grad=True`` and more than one chunk, every chunk is gradient-checkpointed: the forward
    keeps only the chunk outputs and the backward recomputes one chunk at a time, so memory stays
    at one chunk's graph (a single chunk keeps its graph: recomputing it would only cost time).
    ``prune``: as in :func:`render_rays` (for renders whose only gradient is the pose's).
    """
    dev = model.device
    dt = model.grids["middle"].dtype  # float32 (float64 in gradient checks)
    c2w_t = torch.as_tensor(c2w, device=dev)
    c2w_t = c2w_t.to(dt) if c2w_t.dtype != dt else c2w_t
    u, v, h, w = image_pixels(camera, scale)
    ut = torch.as_tensor(u, device=dev, dtype=dt)
    vt = torch.as_tensor(v, device=dev, dtype=dt)
    d_all = None
    dmax = None
    if depth is not None:
        d = torch.as_tensor(depth, device=dev, dtype=dt)
        d_all = _depth_at(d, camera, u, v, h, w)
        dmax = d_all.max() if d_all.numel() else None
    outs: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
    ctx = torch.enable_grad() if grad else torch.no_grad()
    with ctx:
        rays_o, rays_d = camera_rays(camera, c2w_t, ut, vt)
        for a in range(0, h * w, cfg.ray_batch):
            sl = slice(a, min(a + cfg.ray_batch, h * w))
            dc = None if d_all is None else d_all[sl]

            def chunk(o, dd, dc=dc):
                r = render_rays(model, o, dd, dc, cfg, stage, grids=grids, depth_max=dmax, prune=prune)
                return r.depth, r.rgb, r.depth_var

            if grad and torch.is_grad_enabled() and rays_o.requires_grad and h * w > cfg.ray_batch:
                outs.append(checkpoint(chunk, rays_o[sl], rays_d[sl], use_reentrant=False))
            else:
                outs.append(chunk(rays_o[sl], rays_d[sl]))
    depth_img = torch.cat([o[0] for o in outs]).reshape(h, w)
    rgb_img = torch.cat([o[1] for o in outs]).reshape(h, w, 3)
    var_img = torch.cat([o[2] for o in outs]).reshape(h, w)
    return RenderOut(depth=depth_img, rgb=rgb_img, depth_var=var_img)
