"""Event odometry: the pose of frame t from the last RGB-D frame and the events since, no map.

The event generation model gives the log intensity of frame t at every pixel p from the
reference frame's image and the events summed since it (``EventWindow.acc``):

    L_t(p) = ln(gray(I_ref)(p)) + C · (pos(p) − neg(p)).

Each reference pixel q with valid depth D(q) is a 3-D point of known log intensity ln I_ref(q);
at the right pose it lands where L_t holds the same value (brightness constancy). The residual
of q at a pose c2w of frame t is

    r(q) = (L_t(π(c2w⁻¹ · c2w_ref · D(q) K⁻¹ q̃)) − ln I_ref(q)) / C     (units of events),

sampled bilinearly, weighted down to 0 where the point leaves the image (over one pixel), 0
behind the camera and, with an offset event camera, by the share of the event camera's coverage
there (``Dataset.event_coverage``: where it sees nothing, "no events" says nothing). This is
direct RGB-D odometry (photometric alignment of a frame with depth to the next) with the next
frame's image rebuilt from events. It is solved by Levenberg-Marquardt (``slam.solver``) over
6 DoF on an image pyramid (2x area means; coarse levels first, to widen the basin from a few
pixels to a few pixels at the coarsest level), with Cauchy weights for pixels that break the
model (occlusions, depth holes, event noise, the C quantisation of small changes).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F

from ..geometry import PinholeCamera
from .solver import lm_pose

#: LM steps per pyramid level, finest first (4 levels: 320x240 .. 40x30 for a 320x240 run).
ITERS = (2, 3, 4, 4)
#: Cauchy scale of the residuals, in events.
ROBUST = 2.0



def halve(img: torch.Tensor, valid: torch.Tensor | None = None
          ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(H, W) -> (H // 2, W // 2) 2x2 means; with ``valid`` (H, W) bool, the mean over the valid
    pixels of each 2x2 block and the blocks with any (a depth map with holes)."""
    h, w = img.shape[0] // 2 * 2, img.shape[1] // 2 * 2
    x = img[:h, :w][None, None]
    if valid is None:
        return F.avg_pool2d(x, 2)[0, 0], None
    m = valid[:h, :w].to(img.dtype)[None, None]
    s = F.avg_pool2d(x * m, 2)[0, 0]
    c = F.avg_pool2d(m, 2)[0, 0]
    ok = c > 0
    return torch.where(ok, s / c.clamp_min(1e-12), torch.zeros_like(s)), ok


def halve_camera(cam: PinholeCamera) -> PinholeCamera:
    """The camera of :func:`halve`'s output: the image cut to even sides (which keeps the
    intrinsics), then scaled by one half."""
    h, w = cam.height // 2, cam.width // 2
    return replace(cam, height=2 * h, width=2 * w).scaled(h, w)


@dataclass
class Level:
    """One pyramid level: camera, target L_t (h, w), reference points in the reference camera
    frame (M, 3) and their log intensities (M,); coverage (h, w) float in [0, 1], the share of
    each pixel the event camera sees, or None (all)."""

    cam: PinholeCamera
    target: torch.Tensor
    points: torch.Tensor
    values: torch.Tensor
    coverage: torch.Tensor | None = None


def build_levels(cam: PinholeCamera, ref_log: np.ndarray, ref_depth: np.ndarray,
                 events: np.ndarray, contrast: float, n_levels: int, device: torch.device,
                 min_grad: float = 0.0, coverage: np.ndarray | None = None) -> list[Level]:
    """Pyramid levels, finest first. ref_log (H, W) ln gray of the reference, ref_depth (H, W)
    metres (0 = none), events (2, H, W) [neg, pos] summed since the reference, coverage (H, W)
    bool the pixels the event camera sees (None = all; 2x2 means on the coarser levels).
    Reference pixels whose log-intensity gradient (per pixel, at that level) is below
    ``min_grad`` carry no information and are left out."""
    lt = torch.as_tensor(ref_log, dtype=torch.float32, device=device)
    ev = torch.as_tensor(np.asarray(events), dtype=torch.float32, device=device)
    target = lt + contrast * (ev[1] - ev[0])
    depth = torch.as_tensor(np.asarray(ref_depth), dtype=torch.float32, device=device)
    valid = depth > 0
    cover = (None if coverage is None
             else torch.as_tensor(np.asarray(coverage), dtype=torch.float32, device=device))
    levels = []
    for i in range(n_levels):
        if i > 0:
            cam = halve_camera(cam)
            lt, _ = halve(lt)
            target, _ = halve(target)
            depth, valid = halve(depth, valid)
            if cover is not None:
                cover, _ = halve(cover)
        gy, gx = torch.gradient(lt)
        keep = valid & (torch.sqrt(gx * gx + gy * gy) >= min_grad)
        v, u = torch.nonzero(keep, as_tuple=True)
        z = depth[v, u]
        pts = torch.stack([(u.float() - cam.cx) / cam.fx * z, (v.float() - cam.cy) / cam.fy * z, z],
                          -1)
        levels.append(Level(cam, target, pts, lt[v, u], cover))
    return levels


def level_residuals(level: Level, ref_c2w: torch.Tensor, c2w: torch.Tensor, contrast: float
                    ) -> torch.Tensor:
    """(M,) residuals of the level's reference points at pose c2w (4, 4) of frame t
    (0 beyond one pixel outside the image and behind the camera; times the event camera's
    coverage there, bilinear, with ``level.coverage``)."""
    rel = torch.linalg.inv(c2w) @ ref_c2w
    p = level.points @ rel[:3, :3].T + rel[:3, 3]
    z = p[:, 2]
    front = z > 1e-3
    zs = torch.where(front, z, torch.ones_like(z))
    cam = level.cam
    u = cam.fx * p[:, 0] / zs + cam.cx
    v = cam.fy * p[:, 1] / zs + cam.cy
    h, w = level.target.shape
    # weight 1 inside the image, falling linearly to 0 one pixel beyond its border: a point
    # crossing the border changes the cost continuously (a hard mask made the finite-difference
    # Jacobian jump on the points that lie on the border)
    edge = torch.minimum(torch.minimum(u, w - 1 - u), torch.minimum(v, h - 1 - v))
    wgt = torch.where(front, (edge + 1.0).clamp(0.0, 1.0), torch.zeros_like(u))
    grid = torch.stack([(2 * u + 1) / w - 1, (2 * v + 1) / h - 1], -1)[None, None]
    s = F.grid_sample(level.target[None, None], grid, mode="bilinear", padding_mode="border",
                      align_corners=False)[0, 0, 0]
    if level.coverage is not None:
        wgt = wgt * F.grid_sample(level.coverage[None, None], grid, mode="bilinear",
                                  padding_mode="border", align_corners=False)[0, 0, 0]
    return wgt * (s - level.values) / contrast


def event_odometry(levels: list[Level], ref_c2w: np.ndarray, init_c2w: np.ndarray,
                   contrast: float, iters: tuple[int, ...], robust: float | None,
                   rotation_only: bool = False, trans_sigma: float | None = None) -> np.ndarray:
    """The pose (4, 4) float64 of frame t: LM from ``init_c2w`` on each level, coarsest first,
    with ``iters[i]`` steps on level i (finest first, as ``levels``). ``trans_sigma`` (m): a
    Gaussian prior on the translation's change from ``init_c2w`` (None = none), in units of the
    finest level's residuals (the coarser levels' cost is scaled to it by their point count)."""
    dev = levels[0].target.device
    ref = torch.as_tensor(np.asarray(ref_c2w), dtype=torch.float32, device=dev)
    c2w = torch.as_tensor(np.asarray(init_c2w), dtype=torch.float32, device=dev)
    for level, n in reversed(list(zip(levels, iters, strict=True))):
        if n <= 0 or level.points.shape[0] < 6:
            continue
        prior = (0.0, 0.0)
        if trans_sigma:
            share = level.points.shape[0] / max(1, levels[0].points.shape[0])
            prior = (share / trans_sigma ** 2, 0.0)
        res = lm_pose(lambda T, lv=level: level_residuals(lv, ref, T, contrast), c2w, n,
                      rotation_only=rotation_only, robust=robust, prior=prior)
        c2w = res.c2w
    out = c2w.double().cpu().numpy()
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


__all__ = ["ITERS", "Level", "ROBUST", "build_levels", "event_odometry",
           "halve", "halve_camera", "level_residuals"]
