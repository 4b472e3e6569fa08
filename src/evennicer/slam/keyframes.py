"""Keyframes and the mapping window (NICE-SLAM's).

A keyframe is a mapped RGB-D frame kept for later windows: its image, depth and estimated
pose (updated by bundle adjustment). Frame 0 is always the first keyframe; afterwards a mapped
frame becomes one when it is the first mapped frame of a new ``keyframe_every`` block (which is
``t % keyframe_every == 0`` for NICE-SLAM's schedules, and still works when ``keyframe_every``
is not a multiple of the mapping interval).

Window = up to ``window - 2`` keyframes chosen among all keyframes but the last, then the last
keyframe, then the current frame (``CURRENT``). Selection methods:

* ``overlap`` (NICE-SLAM): 100 random pixels of the current frame, 16 points per ray uniformly in
  [0.8 D, D + 0.5], projected into every keyframe with its estimated pose; keyframes with some
  points inside (20 px margin, in front) are candidates, chosen **at random** (the original
  sorts and then shuffles, which discards the order);
* ``overlap_topk``: the same candidates, the ``k`` with the largest overlap;
* ``global``: ``k`` random keyframes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import PinholeCamera, inv_se3, project

CURRENT = -1  # index of the current frame in a window


@dataclass
class Keyframe:
    """index: frame index; rgb (H, W, 3) float32; depth (H, W) float32 m; est_c2w (4, 4)
    float64 (bundle adjustment updates it); gt_c2w (4, 4) float64 or None (evaluation only)."""

    index: int
    rgb: np.ndarray
    depth: np.ndarray
    est_c2w: np.ndarray
    gt_c2w: np.ndarray | None = None


def keyframe_due(t: int, keyframes: list[Keyframe], every: int) -> bool:
    """Whether mapped frame ``t`` becomes a keyframe (frame 0 / first mapped frame always)."""
    if not keyframes:
        return True
    last = keyframes[-1].index
    return t // every > last // every


def overlap_fraction(cur_depth: np.ndarray, cur_c2w: np.ndarray, keyframes: list[Keyframe],
                     camera: PinholeCamera, rng: np.random.Generator, n_pixels: int = 100,
                     n_points: int = 16, margin: int = 20) -> np.ndarray:
    """Fraction of points sampled in front of the current frame's surface that each keyframe sees.

    cur_depth (H, W) m; cur_c2w (4, 4). Returns (len(keyframes),) in [0, 1]. Pixels with zero
    depth give no points (the original would place them at [0, 0.5] m).
    """
    h, w = cur_depth.shape
    rows = rng.integers(0, h, n_pixels)
    cols = rng.integers(0, w, n_pixels)
    d = cur_depth[rows, cols].astype(np.float64)
    keep = d > 0
    if not keep.any() or not keyframes:
        return np.zeros(len(keyframes))
    rows, cols, d = rows[keep], cols[keep], d[keep]
    t = np.linspace(0.0, 1.0, n_points)
    z = 0.8 * d[:, None] * (1 - t) + (d[:, None] + 0.5) * t  # (M, n_points)
    x = (cols[:, None] - camera.cx) / camera.fx * z
    y = (rows[:, None] - camera.cy) / camera.fy * z
    pc = np.stack([x, y, z], -1).reshape(-1, 3)
    pw = pc @ cur_c2w[:3, :3].T + cur_c2w[:3, 3]
    out = np.zeros(len(keyframes))
    for k, kf in enumerate(keyframes):
        uv, zc = project(camera, inv_se3(kf.est_c2w), pw)
        inside = ((zc > 0) & (uv[:, 0] > margin) & (uv[:, 0] < w - margin)
                  & (uv[:, 1] > margin) & (uv[:, 1] < h - margin))
        out[k] = inside.mean()
    return out


def select_keyframes(keyframes: list[Keyframe], k: int, method: str, cur_depth: np.ndarray,
                     cur_c2w: np.ndarray, camera: PinholeCamera, rng: np.random.Generator
                     ) -> list[int]:
    """Choose up to ``k`` indices into ``keyframes`` (the caller passes all keyframes but the
    last). Returns positions, sorted ascending."""
    n = len(keyframes)
    if n == 0 or k <= 0:
        return []
    if method == "global":
        sel = rng.permutation(n)[:k]
        return sorted(int(i) for i in sel)
    frac = overlap_fraction(cur_depth, cur_c2w, keyframes, camera, rng)
    cand = np.nonzero(frac > 0)[0]
    if method == "overlap_topk":
        order = cand[np.argsort(-frac[cand], kind="stable")]
        return sorted(int(i) for i in order[:k])
    if method == "overlap":
        cand = cand[rng.permutation(len(cand))]
        return sorted(int(i) for i in cand[:k])
    raise ValueError(f"unknown keyframe selection {method!r}")


def build_window(keyframes: list[Keyframe], window: int, method: str, cur_depth: np.ndarray,
                 cur_c2w: np.ndarray, camera: PinholeCamera, rng: np.random.Generator
                 ) -> list[int]:
    """The mapping window as positions into ``keyframes`` plus ``CURRENT`` last:
    up to ``window - 2`` selected keyframes, the last keyframe, the current frame."""
    if not keyframes:
        return [CURRENT]
    chosen = select_keyframes(keyframes[:-1], window - 2, method, cur_depth, cur_c2w, camera, rng)
    return chosen + [len(keyframes) - 1, CURRENT]
