"""A synthetic scene written as an RPG DAVIS346 recording (the layout of :mod:`evennicer.data.rpg`),
so that the ``rpg`` / ``rpg_event`` / ``rpg_event_dense`` readers and presets can be run and
tested without the authors' files.

What is written, per frame of the scene's trajectory (``Datasets/`` = ``out``)::

    RPG/<recording>/results/frame%06d.png   8-bit grayscale of the *distorted* camera
    RPG/<recording>/results/depth%06d.png   z-depth x 1000 on the undistorted (pinhole) grid
    RPG/<recording>/traj.txt                OpenCV camera-to-world, row-major 4x4 per line
    RPG/<recording>/traj_density{d}.txt     the poses of the d (N - 1) + 1 dense instants
    RPG_event/<recording>[_density{d}]/events%06d_%06d.png   RGB = [pos, neg, 0]

The frames are ray-cast through the distorted camera directly (each sub-pixel sample's ray is
the undistorted direction of its distorted pixel position), so undistorting them recovers the
pinhole image up to one bilinear interpolation. Depth is the scene mesh ray-cast through the
pinhole camera (Open3D ``RaycastingScene``), standing in for the authors' depth rendered from the
recording's point cloud. Events are the per-pair closed form (reference 9.3) between consecutive
(dense) distorted frames, i.e. on the sensor's own grid as a DAVIS records them.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..data.io import write_depth_png, write_replica_traj
from ..data.rpg import RPG_CAMERA, RPG_DEPTH_SCALE, write_rpg_event_png
from ..errors import DataError
from ..geometry import PinholeCamera
from .intensity import esim_py_log_image
from .pairs import pair_counts

RPG_DISTORTION = tuple(RPG_CAMERA["distortion"])


@dataclass
class RPGExport:
    """Where :func:`export_rpg` wrote a recording: ``path`` (``RPG/<recording>``, the
    ``data.path``), ``events`` (density d -> its event PNG folder), ``camera`` (the files' raw,
    distorted camera) and ``overrides`` (``--set`` lines giving a config that camera)."""

    path: Path
    events: dict[int, Path]
    camera: PinholeCamera
    overrides: list[str] = field(default_factory=list)


def distorted_ray_directions(camera: PinholeCamera, supersample: int = 1,
                             model: str = "radtan") -> np.ndarray:
    """Camera-frame directions (k*k, H*W, 3) float64, z = 1, of the rays through a k x k grid of
    sub-pixel positions of every pixel (the pixel centre for k = 1) of the *distorted* camera
    (``model``: radtan / plumb_bob or equidistant, ``geometry.distort_normalized``): each position
    is undistorted with OpenCV's iterative solver to convergence (``cv2.fisheye`` for equidistant)
    and checked by projecting it back."""
    from ..geometry import distort_normalized

    k = max(1, int(supersample))
    off = (np.arange(k) + 0.5) / k - 0.5
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    pts = np.concatenate([np.stack([u + du, v + dv], -1).reshape(-1, 2) for dv in off for du in off])
    if camera.distortion and any(abs(d) > 0 for d in camera.distortion):
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        dist = np.asarray(camera.distortion, np.float64)
        if model == "equidistant":
            xy = cv2.fisheye.undistortPoints(pts.reshape(-1, 1, 2), camera.K, dist, R=np.eye(3),
                                             P=np.eye(3), criteria=crit).reshape(-1, 2)
        else:
            # OpenCV 4 has the criteria in undistortPointsIter, OpenCV 5 in undistortPoints itself
            solve = getattr(cv2, "undistortPointsIter", cv2.undistortPoints)
            xy = solve(pts.reshape(-1, 1, 2), camera.K, dist, R=np.eye(3), P=np.eye(3),
                       criteria=crit).reshape(-1, 2)
        xyd = distort_normalized(xy, model, camera.distortion)
        back = np.stack([camera.fx * xyd[:, 0] + camera.cx, camera.fy * xyd[:, 1] + camera.cy], 1)
        err = np.abs(back - pts).max(1)
        if not err.max() < 1e-6:
            k = int(np.argmax(err))
            raise DataError(f"distortion {list(camera.distortion)}: no undistorted ray reprojects to "
                            f"pixel ({pts[k, 0]:.2f}, {pts[k, 1]:.2f}) of the {camera.width}x"
                            f"{camera.height} camera (off by {err[k]:.3g} px); the model folds over "
                            "inside the image, expected a milder distortion")
    else:
        xy = np.stack([(pts[:, 0] - camera.cx) / camera.fx, (pts[:, 1] - camera.cy) / camera.fy], 1)
    d = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    return d.reshape(k * k, camera.height * camera.width, 3)


def render_distorted(scene: Any, c2w: np.ndarray, camera: PinholeCamera, supersample: int = 2,
                     dirs: np.ndarray | None = None) -> np.ndarray:
    """rgb (H, W, 3) float32 in [0, 1] of ``scene`` (a ``data.synth.Scene``) seen at ``c2w`` by
    the distorted ``camera``: the mean of the k x k sub-pixel rays' surface colours (0 on a
    miss). ``dirs``: :func:`distorted_ray_directions` of the same camera and k, if computed."""
    if dirs is None:
        dirs = distorted_ray_directions(camera, supersample)
    flat = dirs.reshape(-1, 3)
    t, ids, wdir = scene.cast(c2w, flat.astype(np.float32))
    hit = np.isfinite(t)
    col = np.zeros((len(flat), 3), np.float32)
    if hit.any():
        pts = np.asarray(c2w, np.float64)[:3, 3] + wdir[hit].astype(np.float64) * t[hit, None]
        col[hit] = scene.surface_colour(pts, ids[hit])
    return col.reshape(dirs.shape[0], -1, 3).mean(0).reshape(camera.height, camera.width, 3)


def to_gray8(rgb: np.ndarray) -> np.ndarray:
    """rgb (H, W, 3) float [0, 1] -> (H, W) uint8 gray, OpenCV's 0.299 R + 0.587 G + 0.114 B."""
    u8 = np.round(np.clip(np.asarray(rgb, np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)
    return cv2.cvtColor(u8, cv2.COLOR_RGB2GRAY)


def camera_overrides(camera: PinholeCamera) -> list[str]:
    """``--set`` lines that give a config this (raw) camera and the RPG depth scale."""
    dist = "[" + ", ".join(repr(float(d)) for d in camera.distortion) + "]"
    return [f"camera.height={camera.height}", f"camera.width={camera.width}",
            f"camera.fx={camera.fx!r}", f"camera.fy={camera.fy!r}", f"camera.cx={camera.cx!r}",
            f"camera.cy={camera.cy!r}", f"camera.distortion={dist}",
            f"camera.png_depth_scale={RPG_DEPTH_SCALE!r}"]


def export_rpg(scene: Any, out: str | Path, *, recording: str = "recording0",
               camera: PinholeCamera | None = None,
               distortion: tuple[float, ...] | list[float] | None = RPG_DISTORTION,
               frames: int | None = None, densities: tuple[int, ...] = (1,), supersample: int = 2,
               contrast: float = 0.1, force: bool = False) -> RPGExport:
    """Write ``scene`` (a ``data.synth.Scene`` with a trajectory and timestamps) under ``out``
    (the ``Datasets/`` folder) as an RPG recording (module doc). ``camera``: the pinhole camera
    (default ``scene.camera``); ``distortion``: OpenCV coefficients of the written frames
    (default the DAVIS346 calibration's 8; None or [] = none); ``frames``: the first N of the
    trajectory; ``densities``: event image sets to write, d = 1 -> ``RPG_event/<recording>``,
    d > 1 -> ``RPG_event/<recording>_density{d}`` with ``traj_density{d}.txt``; ``contrast``:
    the per-pair ESIM threshold C. Refuses to overwrite unless ``force``."""
    cam = camera or scene.camera
    if cam is None:
        raise DataError("export_rpg: the scene has no camera; pass camera=")
    raw = replace(cam, distortion=tuple(float(d) for d in (distortion or ())))
    pin = raw.undistorted()
    ts_all = np.asarray(scene.timestamps, np.float64)
    n = len(ts_all) if frames is None else int(frames)
    if not 2 <= n <= len(ts_all):
        raise DataError(f"export_rpg: frames={n}; expected 2..{len(ts_all)} (the scene's frames)")
    ts = ts_all[:n]
    dens = sorted({int(d) for d in densities})
    if not dens or dens[0] < 1:
        raise DataError(f"export_rpg: densities={list(densities)}; expected integers >= 1")
    out = Path(out)
    rec = out / "RPG" / recording
    ev_dirs = {d: out / "RPG_event" / (recording if d == 1 else f"{recording}_density{d}") for d in dens}
    for p in [rec, *ev_dirs.values()]:
        if p.exists():
            if not force:
                raise DataError(f"{p}: exists; pass force=True to overwrite it")
            shutil.rmtree(p)
    res = rec / "results"
    res.mkdir(parents=True)

    dirs = distorted_ray_directions(raw, supersample)
    cache: dict[float, np.ndarray] = {}

    def gray_at(t: float) -> np.ndarray:
        key = round(float(t), 9)
        if key not in cache:
            cache[key] = to_gray8(render_distorted(scene, scene.pose_at(t), raw, supersample, dirs))
        return cache[key]

    poses = np.asarray(scene.pose_at(ts), np.float64)
    frame_keys = {round(float(t), 9) for t in ts}
    for i, (t, c2w) in enumerate(zip(ts, poses)):
        if not cv2.imwrite(str(res / f"frame{i:06d}.png"), gray_at(t)):
            raise DataError(f"{res / f'frame{i:06d}.png'}: cannot write PNG")
        _, depth = scene.render(c2w, pin, supersample=1)
        write_depth_png(res / f"depth{i:06d}.png", depth, RPG_DEPTH_SCALE)
    write_replica_traj(rec / "traj.txt", poses)

    for d, folder in ev_dirs.items():
        td = np.interp(np.arange(d * (n - 1) + 1) / d, np.arange(n), ts)
        if d > 1:
            write_replica_traj(rec / f"traj_density{d}.txt", np.asarray(scene.pose_at(td), np.float64))
        folder.mkdir(parents=True)
        prev = esim_py_log_image(gray_at(td[0]))
        for j in range(1, len(td)):
            cur = esim_py_log_image(gray_at(td[j]))
            counts = pair_counts(prev, cur, contrast, contrast, is_log=True)
            write_rpg_event_png(folder / f"events{j - 1:06d}_{j:06d}.png", counts)
            prev = cur
        for key in [key for key in cache if key not in frame_keys]:
            del cache[key]  # sub-frame renders are not needed again
    return RPGExport(rec, ev_dirs, raw, camera_overrides(raw))
