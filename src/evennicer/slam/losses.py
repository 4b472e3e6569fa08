"""RGB-D losses of the tracker and the mapper (NICE-SLAM's).

Both are *sums* over rays, as in NICE-SLAM, so their scale depends on the pixel count (Adam is
nearly invariant to it). Pure functions of tensors; no model, no config objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class LossOut:
    """loss: scalar; depth_residual: median |D - D_hat| over the rays used (m, float, detached);
    n_used: number of rays that entered the loss."""

    loss: torch.Tensor
    depth_residual: float
    n_used: int
    select: float = float("nan")


def tracking_loss(gt_depth: torch.Tensor, gt_rgb: torch.Tensor, depth: torch.Tensor,
                  rgb: torch.Tensor, depth_var: torch.Tensor, w_color: float,
                  handle_dynamic: bool = True) -> LossOut:
    """NICE-SLAM tracking loss.

    gt_depth (N,), gt_rgb (N, 3), depth (N,), rgb (N, 3), depth_var (N,) (detached here).
    r = |D - D_hat| / sqrt(var + 1e-10); rays with D > 0 are used, and with ``handle_dynamic``
    only those with r < 10 * median(r) (the median over rays with D > 0; the original takes it
    over all rays including D = 0, which only matters when depth holes exist).
    L = sum r + w_color * sum |c - c_hat| over the used rays.
    """
    var = depth_var.detach()
    err = (gt_depth - depth).abs()
    r = err / torch.sqrt(var + 1e-10)
    valid = gt_depth > 0
    mask = valid
    if handle_dynamic and bool(valid.any()):
        med = r.detach()[valid].median()
        mask = valid & (r.detach() < 10 * med)
    n = int(mask.sum())
    if n == 0:
        nan = torch.full((), float("nan"), dtype=depth.dtype, device=depth.device)
        return LossOut(nan + 0 * depth.sum(), float("nan"), 0)
    loss = r[mask].sum()
    if w_color > 0:
        loss = loss + w_color * (gt_rgb - rgb).abs()[mask].sum()
    resid = float(err.detach()[mask].median())
    # Selection score for the best pose: the plain mean residual over every valid ray. Unlike the
    # loss it does not reward poses that push rays out of the outlier mask or raise the variance.
    with torch.no_grad():
        select = err[valid].mean()
        if w_color > 0:
            select = select + w_color * (gt_rgb - rgb).abs()[valid].sum(-1).mean()
    return LossOut(loss, resid, n, float(select))


def mapping_loss(gt_depth: torch.Tensor, gt_rgb: torch.Tensor, depth: torch.Tensor,
                 rgb: torch.Tensor, w_color: float, use_color: bool) -> torch.Tensor:
    """NICE-SLAM mapping loss: sum over D > 0 of |D - D_hat|, plus in the colour stage
    ``w_color`` * sum over all rays and channels of |c - c_hat| (zero-depth rays included, as
    in the original). gt_depth (N,), gt_rgb (N, 3), depth (N,), rgb (N, 3) -> scalar."""
    valid = gt_depth > 0
    loss = (gt_depth - depth).abs()[valid].sum()
    if use_color and w_color > 0:
        loss = loss + w_color * (gt_rgb - rgb).abs().sum()
    return loss


def occupancy_loss(raw: torch.Tensor, z: torch.Tensor, gt_depth: torch.Tensor, tau: float,
                   band: float | None = None) -> torch.Tensor:
    """Direct occupancy supervision along the rays (not in NICE-SLAM; ``mapping.w_occupancy``).

    raw (N, S) logits at ray parameters z (N, S), gt_depth (N,). Target alpha
    y = sigmoid((z - D) / tau): free space in front of the measured surface, occupied behind it,
    a logistic ramp of width ~4 tau in between. BCE of sigmoid(10 raw) against y, summed over rays
    with D > 0 of the mean over their samples with z < D + band (default max(5 tau, 5 cm); the
    space far behind a surface is unobserved). Keeps the occupancy a smooth function of depth,
    so the rendered depth stays differentiable in the camera pose (a step narrower than the
    sample spacing gives the tracker no depth gradient).
    """
    band = max(5.0 * tau, 0.05) if band is None else band
    d = gt_depth[:, None]
    valid = (gt_depth > 0)[:, None] & (z < d + band)
    y = torch.sigmoid((z - d) / tau)
    bce = torch.nn.functional.binary_cross_entropy_with_logits(10.0 * raw, y, reduction="none")
    per_ray = (bce * valid).sum(-1) / valid.sum(-1).clamp(min=1)
    return per_ray.sum()
