"""The event camera of an RGB-D + event rig: :class:`Rig` (built from the ``event_camera`` config
section by :func:`rig_from_config`), its hot-pixel filter, and the warp of its event images into
the RGB-D camera's frame grid (:class:`GridWarp`), which ``attach_events`` applies.

Conventions (``config.schema.EventCameraConfig``): p_rgb = T_rgb_event p_event, so the event
camera's camera-to-world pose is c2w_rgb @ T_rgb_event; clocks: t_rgb = t_event + time_offset.

The warp is backward: each pixel of the frame grid (the undistorted, cropped, resized RGB-D camera
a run sees) is lifted with a depth (the latest RGB-D frame's, or a plane), moved into the event
camera and projected through its lens; the event image is sampled there, nearest event pixel,
averaged over k x k sub-pixel points where the event camera is the finer one. Counts are not
scaled by the pixel-area ratio: an event pixel's count is a number of threshold crossings of the
log intensity it sees, which does not grow with its area, so a count per event pixel is the count
a co-located pixel would have (measured, docs/design.md "Rigs").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import EventCameraConfig
from ..geometry import PinholeCamera, project_distorted
from .eventset import Events


@dataclass(frozen=True, eq=False)
class Rig:
    """The event camera. ``camera``: its sensor size, intrinsics and distortion coefficients
    (raw, distorted); ``model``: ``radtan`` or ``equidistant``; ``T_rgb_event`` (4, 4) float64;
    ``time_offset`` s; ``colocated``: the event camera is the RGB camera's raw sensor (the
    defaults), so its images take the frames' own steps (``Dataset.prepare_events``), as before
    rigs existed; ``hot_pixels`` ((x, y), ...); ``hot_pixel_factor`` or None; ``warp_depth``
    (``rgbd`` / ``plane``) and ``plane_depth`` m."""

    camera: PinholeCamera
    model: str
    T_rgb_event: np.ndarray
    time_offset: float
    colocated: bool
    hot_pixels: tuple[tuple[int, int], ...] = ()
    hot_pixel_factor: float | None = None
    warp_depth: str = "rgbd"
    plane_depth: float = 2.0

    @property
    def T_event_rgb(self) -> np.ndarray:
        """(4, 4): RGB-camera to event-camera coordinates."""
        return np.linalg.inv(self.T_rgb_event)

    def event_pose(self, c2w_rgb: np.ndarray) -> np.ndarray:
        """The event camera's camera-to-world (4, 4) at the RGB camera's ``c2w_rgb`` (4, 4)."""
        return np.asarray(c2w_rgb, np.float64) @ self.T_rgb_event

    def calibration(self) -> dict:
        """The ``event_camera`` keys of this rig's calibration (what ``rig.yaml`` holds)."""
        c = self.camera
        return {"height": int(c.height), "width": int(c.width), "fx": float(c.fx), "fy": float(c.fy),
                "cx": float(c.cx), "cy": float(c.cy), "distortion_model": self.model,
                "distortion": [float(v) for v in c.distortion],
                "T_rgb_event": [[float(v) for v in row] for row in self.T_rgb_event],
                "time_offset": float(self.time_offset)}


def rig_from_config(cfg: EventCameraConfig, rgb_raw: PinholeCamera) -> Rig:
    """The rig of ``cfg`` beside the RGB camera ``rgb_raw`` (the dataset's raw, distorted camera:
    null intrinsics take its values, and with a null distortion too its distortion)."""
    T = np.asarray(cfg.T_rgb_event, np.float64)
    if cfg.height is None:  # the loader checked that the six intrinsics come together
        dist = rgb_raw.distortion if cfg.distortion is None else tuple(cfg.distortion)
        model = "radtan" if cfg.distortion is None else cfg.distortion_model
        cam = PinholeCamera(rgb_raw.height, rgb_raw.width, rgb_raw.fx, rgb_raw.fy, rgb_raw.cx,
                            rgb_raw.cy, tuple(float(v) for v in dist))
        colocated = cfg.distortion is None and np.array_equal(T, np.eye(4))
    else:
        cam = PinholeCamera(int(cfg.height), int(cfg.width), float(cfg.fx), float(cfg.fy),
                            float(cfg.cx), float(cfg.cy), tuple(float(v) for v in cfg.distortion or ()))
        model, colocated = cfg.distortion_model, False
    return Rig(cam, "radtan" if model == "plumb_bob" else model, T, float(cfg.time_offset), colocated,
               tuple((int(p[0]), int(p[1])) for p in cfg.hot_pixels), cfg.hot_pixel_factor,
               cfg.warp_depth, float(cfg.plane_depth))


# --------------------------------------------------------------------------- hot pixels


def hot_pixel_mask(counts: np.ndarray, factor: float) -> np.ndarray:
    """Pixels (H, W) bool whose event count ``counts`` (H, W) over a recording exceeds ``factor``
    x the median count of the pixels with at least one event."""
    c = np.asarray(counts)
    active = c[c > 0]
    if active.size == 0:
        return np.zeros(c.shape, bool)
    return c > factor * float(np.median(active))


def drop_hot_pixels(ev: Events, rig: Rig) -> tuple[Events, int]:
    """``ev`` without the events of the rig's listed hot pixels and, with ``hot_pixel_factor``,
    of the pixels :func:`hot_pixel_mask` flags over ``ev`` as a whole. Returns the kept events
    and the number of pixels dropped."""
    if not rig.hot_pixels and rig.hot_pixel_factor is None:
        return ev, 0
    h, w = int(rig.camera.height), int(rig.camera.width)
    hot = np.zeros((h, w), bool)
    for x, y in rig.hot_pixels:
        if x < w and y < h:
            hot[y, x] = True
    idx = ev.y.astype(np.int64) * w + ev.x.astype(np.int64)
    if rig.hot_pixel_factor is not None:
        hot |= hot_pixel_mask(np.bincount(idx, minlength=h * w).reshape(h, w), rig.hot_pixel_factor)
    return ev.take(~hot.ravel()[idx]), int(hot.sum())


# --------------------------------------------------------------------------- the warp


def grid_to_event_pixels(grid: PinholeCamera, depth: np.ndarray, rig: Rig, k: int = 1
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Event-sensor positions u, v (k*k, h, w) float64 of k x k sub-pixel points of every pixel
    of the frame grid ``grid`` (an undistorted pinhole camera of h x w pixels), lifted to the
    z-depth ``depth`` (h, w) m (values <= 0: ``rig.plane_depth``), moved into the event camera
    (``rig.T_event_rgb``) and projected through its lens. NaN behind the event camera."""
    h, w = int(grid.height), int(grid.width)
    z = np.asarray(depth, np.float64)
    z = np.where(z > 0, z, rig.plane_depth)
    off = (np.arange(k) + 0.5) / k - 0.5
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    us = np.stack([u + du for dv in off for du in off])
    vs = np.stack([v + dv for dv in off for du in off])
    pts = np.stack([(us - grid.cx) / grid.fx * z, (vs - grid.cy) / grid.fy * z,
                    np.broadcast_to(z, us.shape)], -1).reshape(-1, 3)
    T = rig.T_event_rgb
    uv, _ = project_distorted(rig.camera, rig.model, pts @ T[:3, :3].T + T[:3, 3])
    return uv[:, 0].reshape(k * k, h, w), uv[:, 1].reshape(k * k, h, w)


def subsamples(grid: PinholeCamera, rig: Rig) -> int:
    """k of the warp: event pixels per frame-grid pixel along the finer axis, rounded up (1..4)."""
    r = max(rig.camera.fx / grid.fx, rig.camera.fy / grid.fy)
    return int(np.clip(np.ceil(r - 1e-9), 1, 4))


class GridWarp:
    """Event images (2, H_e, W_e) of ``rig``'s sensor -> (2, h, w) float32 on the frame grid
    ``grid``, through a depth map (h, w) (see :func:`grid_to_event_pixels`; the mean over the k x k
    sub-pixel points of the nearest event pixel's count, 0 outside the sensor)."""

    def __init__(self, grid: PinholeCamera, rig: Rig, depth: np.ndarray):
        self.k = subsamples(grid, rig)
        u, v = grid_to_event_pixels(grid, depth, rig, self.k)
        H, W = int(rig.camera.height), int(rig.camera.width)
        with np.errstate(invalid="ignore"):
            iu, iv = np.rint(u), np.rint(v)
            inside = (iu >= 0) & (iu < W) & (iv >= 0) & (iv < H)
        self.idx = np.where(inside, np.nan_to_num(iv) * W + np.nan_to_num(iu), 0).astype(np.int64)
        self.inside = inside
        self.shape = (H, W)
        #: (h, w) bool: frame pixels at least half of whose sub-pixel points the sensor sees
        self.coverage = inside.mean(0) >= 0.5

    def __call__(self, counts: np.ndarray) -> np.ndarray:
        c = np.asarray(counts)
        if c.shape[-2:] != self.shape:
            raise ValueError(f"GridWarp: event image {c.shape[-1]}x{c.shape[-2]}, the rig's sensor "
                             f"is {self.shape[1]}x{self.shape[0]}")
        flat = c.reshape(2, -1).astype(np.float32)
        vals = np.where(self.inside[None], flat[:, self.idx], np.float32(0.0))  # (2, k*k, h, w)
        return vals.mean(1, dtype=np.float32)
