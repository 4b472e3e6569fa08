"""Pinhole camera (OpenCV convention): intrinsics, distortion, crop/resize, rays, projection."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import torch


def scaled_size(height: int, width: int, scale: float) -> tuple[int, int]:
    """(h, w) = (int(H s), int(W s)), at least 1 x 1: the size of an image rendered or
    down-sampled at ``scale`` (the original's ``render_img_rescale``). The one definition shared
    by low-resolution renders, the event loss and Event-Net training."""
    return max(1, int(height * scale)), max(1, int(width * scale))


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of an image of ``height`` x ``width`` pixels. Pixel (u, v) = (column, row);
    the centre of the top-left pixel is (0, 0). ``distortion`` is OpenCV's k1 k2 p1 p2 [k3...]."""

    height: int
    width: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = field(default_factory=tuple)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    def undistorted(self) -> PinholeCamera:
        return replace(self, distortion=())

    def crop(self, edge: int) -> PinholeCamera:
        """Cut ``edge`` pixels from every border."""
        if edge <= 0:
            return self
        return replace(self, height=self.height - 2 * edge, width=self.width - 2 * edge,
                       cx=self.cx - edge, cy=self.cy - edge)

    def scaled(self, height: int, width: int) -> PinholeCamera:
        """The camera of the same image resized to ``height`` x ``width`` (pixel-area aligned)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, height=height, width=width, fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5)

    def pixel_grid(self, height: int | None = None, width: int | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres of a (height, width) grid laid over this image, in this image's pixel
        coordinates: (i + 0.5) * W / w - 0.5. Returns u (h, w), v (h, w) float64.
        One definition shared by low-resolution renders and area down-sampling."""
        h = height or self.height
        w = width or self.width
        u = (np.arange(w) + 0.5) * self.width / w - 0.5
        v = (np.arange(h) + 0.5) * self.height / h - 0.5
        return np.meshgrid(u, v, indexing="xy")


def camera_rays(cam: PinholeCamera, c2w: torch.Tensor, u: torch.Tensor, v: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays through pixels (u, v) (N,) for camera-to-world ``c2w`` (4, 4), differentiable in c2w.

    Returns origins (N, 3) and directions (N, 3) with camera-frame z = 1, so the ray parameter
    equals z-depth: ``p = o + depth * d``.
    """
    u = u.to(c2w.dtype)
    v = v.to(c2w.dtype)
    dirs = torch.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, torch.ones_like(u)], -1)
    rays_d = dirs @ c2w[:3, :3].T
    rays_o = c2w[:3, 3].expand(rays_d.shape)
    return rays_o, rays_d


def project(cam: PinholeCamera, w2c: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) -> pixels (N, 2) and camera z (N,). Points behind have z <= 0."""
    pc = pts @ w2c[:3, :3].T + w2c[:3, 3]
    z = pc[:, 2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    uv = np.stack([cam.fx * pc[:, 0] / zs + cam.cx, cam.fy * pc[:, 1] / zs + cam.cy], -1)
    return uv, z


def backproject(cam: PinholeCamera, depth: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """Depth (H, W) metres -> world points (M, 3) of the pixels with depth > 0."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    pc = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], -1)
    return pc @ c2w[:3, :3].T + c2w[:3, 3]


def warp_depth(cam: PinholeCamera, depth: np.ndarray, src_c2w: np.ndarray, c2w: np.ndarray
               ) -> np.ndarray:
    """The depth map (H, W) of view ``c2w`` seen from another view's depth map (H, W) at
    ``src_c2w`` (both 4 x 4 camera-to-world): every pixel with depth > 0 back-projected, projected
    into the view and kept at its nearest pixel, the nearest surface winning (z-buffer). Pixels
    no point lands on take the nearest depth among their 3 x 3 neighbours (the gaps nearest
    splatting leaves where the view magnifies, when moving closer); 0 where there is none
    either (disocclusions, outside the source view)."""
    h, w = cam.height, cam.width
    out = np.full(h * w, np.inf)
    pts = backproject(cam, np.asarray(depth), np.asarray(src_c2w, np.float64))
    if len(pts):
        uv, z = project(cam, np.linalg.inv(np.asarray(c2w, np.float64)), pts)
        iu = np.rint(uv[:, 0])
        iv = np.rint(uv[:, 1])
        ok = (z > 1e-6) & (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        np.minimum.at(out, (iv[ok] * w + iu[ok]).astype(np.int64), z[ok])
    out = out.reshape(h, w)
    pad = np.pad(out, 1, constant_values=np.inf)
    near = np.min([pad[i:i + h, j:j + w] for i in range(3) for j in range(3)], axis=0)
    out = np.where(np.isfinite(out), out, near)
    out[~np.isfinite(out)] = 0.0
    return out


#: lens distortion models of :func:`distort_normalized`: radtan = plumb_bob (OpenCV / ROS, k1 k2
#: p1 p2 [k3 [k4 k5 k6]]), equidistant (OpenCV fisheye / Kalibr, k1 k2 k3 k4)
DISTORTION_MODELS = ("radtan", "plumb_bob", "equidistant")


def distort_normalized(xy: np.ndarray, model: str, coeffs) -> np.ndarray:
    """Undistorted normalised image points (N, 2) = (X/Z, Y/Z) -> distorted ones (N, 2).

    radtan / plumb_bob (OpenCV's ``projectPoints``): r2 = x^2 + y^2,
    x' = x (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3) + 2 p1 x y + p2 (r2 + 2 x^2),
    y' likewise with p1 (r2 + 2 y^2) + 2 p2 x y; missing coefficients are 0.
    equidistant (OpenCV's ``fisheye.projectPoints``): theta = atan(r),
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), x' = x theta_d / r.
    No coefficients: the points unchanged."""
    xy = np.asarray(xy, np.float64)
    c = [float(v) for v in coeffs]
    if not any(c):
        return xy.copy()
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    if model == "equidistant":
        k1, k2, k3, k4 = (c + [0.0] * 4)[:4]
        r = np.sqrt(r2)
        th = np.arctan(r)
        t2 = th * th
        thd = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        s = np.where(r > 1e-12, thd / np.where(r > 1e-12, r, 1.0), 1.0)
        return np.stack([x * s, y * s], 1)
    if model not in ("radtan", "plumb_bob"):
        raise ValueError(f"distortion model must be one of {', '.join(DISTORTION_MODELS)}, got {model!r}")
    k1, k2, p1, p2, k3, k4, k5, k6 = (c + [0.0] * 8)[:8]
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], 1)


def project_distorted(cam: PinholeCamera, model: str, pts_cam: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N, 3) -> pixels (N, 2) of ``cam`` through its lens (``model``,
    ``cam.distortion``) and z (N,); points with z <= 1e-9 get NaN pixels."""
    p = np.asarray(pts_cam, np.float64)
    z = p[:, 2]
    ok = z > 1e-9
    zs = np.where(ok, z, 1.0)
    xy = distort_normalized(p[:, :2] / zs[:, None], model, cam.distortion)
    uv = np.stack([cam.fx * xy[:, 0] + cam.cx, cam.fy * xy[:, 1] + cam.cy], 1)
    uv[~ok] = np.nan
    return uv, z
