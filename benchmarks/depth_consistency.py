"""How far the depth of a real RGB-D sequence agrees with itself under its ground-truth poses
(docs/benchmarks.md, "Real data: TUM fr1/rpy": how the depth noise grows with range, and the
ground truth's time offset).

    python benchmarks/depth_consistency.py ../shared/data/tum_fr1_rpy_300 [--config tum/cpu]

For frame pairs (i, i + g), g in ``--gaps``, every valid depth pixel of frame i is moved into
frame j with the ground-truth poses and compared with frame j's depth at the pixel it lands on
(nearest; both depths as the preset reads them: undistorted, resized, no range cut). Prints, per
band of frame i's depth, the median |dz| over pairs (residuals above 0.3 m, occlusions, left
out), first for a sweep of time offsets of the ground truth (the offset that fits best is the
one the bands use). A structured-light sensor's depth noise grows with the square of the depth;
the last column, |dz| / z^2, is flat where that holds.

``--colour`` then times the colour images the same way: frame i's depth (ground truth at the best
depth offset) gives 3D points, which are projected into the colour images of frames i and i + g
(g = 1, 2) with the ground truth at ``t + offset + (v / H - 0.5) readout`` for image row v (a
rolling shutter reading the rows top to bottom in ``readout``; 0 = a global shutter); it prints
the mean |gray_i - gray_j| over the points for each offset and each readout. Last, exposure: at
the best offset and readout, the gain a of each pair (least squares, gray_j = a gray_i) and the
disagreement once it is divided out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

BANDS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)
OUTLIER = 0.3  # m: residuals beyond this are occlusions or disocclusions


def pair_residuals(cam, d_i: np.ndarray, d_j: np.ndarray, c2w_i: np.ndarray, c2w_j: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Depth i (H, W) moved into view j and compared with depth j (H, W): (z_i (M,), dz (M,))
    for the pixels of i with depth that land inside j on a pixel with depth."""
    from evennicer.geometry.camera import backproject, project

    h, w = d_i.shape
    z_i = d_i[d_i > 0].astype(np.float64)  # the order backproject uses (np.nonzero)
    pts = backproject(cam, d_i, c2w_i)
    uv, z = project(cam, np.linalg.inv(c2w_j), pts)
    u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (z > 0.1)
    dj = np.zeros_like(z)
    dj[inside] = d_j[v[inside], u[inside]]
    ok = inside & (dj > 0)
    return z_i[ok], z[ok] - dj[ok]


def rolling_projection(cam, pts: np.ndarray, row_c2w: np.ndarray, iters: int = 3
                       ) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) into a rolling-shutter camera whose row v has the pose row_c2w[v]
    ((H, 4, 4)): pixels (N, 2), by ``iters`` fixed-point steps on the row (from the middle
    row's pose)."""
    h = len(row_c2w)
    v = np.full(len(pts), h // 2)
    for _ in range(iters):
        P = row_c2w[np.clip(v, 0, h - 1)]
        pc = np.einsum("nji,nj->ni", P[:, :3, :3], pts - P[:, :3, 3])
        z = np.where(pc[:, 2] > 1e-6, pc[:, 2], np.nan)
        uv = np.stack([cam.fx * pc[:, 0] / z + cam.cx, cam.fy * pc[:, 1] / z + cam.cy], -1)
        v = np.rint(np.nan_to_num(uv[:, 1], nan=h // 2)).astype(np.int64)
    return uv


def bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """img (H, W) at pixels uv (N, 2): (N,), NaN outside."""
    h, w = img.shape
    u, v = uv[:, 0], uv[:, 1]
    out = np.full(len(uv), np.nan)
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (v >= 0) & (u < w - 1) & (v < h - 1)
    u0, v0 = np.floor(u[ok]).astype(np.int64), np.floor(v[ok]).astype(np.int64)
    a, b = u[ok] - u0, v[ok] - v0
    out[ok] = (img[v0, u0] * (1 - a) * (1 - b) + img[v0, u0 + 1] * a * (1 - b)
               + img[v0 + 1, u0] * (1 - a) * b + img[v0 + 1, u0 + 1] * a * b)
    return out


def colour_timing(ds, gt_t, gt_c2w, depth_offset: float, offsets_ms, readouts_ms, step: int
                  ) -> None:
    """Print the photometric disagreement of frame pairs for each colour offset and readout."""
    from evennicer.geometry.camera import backproject
    from evennicer.geometry.poses import interpolate_poses

    ts = np.asarray(ds.timestamps, dtype=np.float64)
    h = ds.camera.height
    pairs = [(i, i + g) for i in range(0, len(ds), step) for g in (1, 2) if i + g < len(ds)]
    frames = {k: ds[k] for k in sorted({k for p in pairs for k in p})}
    gray = {k: f.rgb @ np.array([0.299, 0.587, 0.114]) for k, f in frames.items()}
    pd = interpolate_poses(gt_t, gt_c2w, ts + depth_offset)
    pts = {i: backproject(ds.camera, frames[i].depth, pd[i]) for i, _ in pairs}
    rows = (np.arange(h) / h - 0.5)

    def samples(i: int, j: int, off: float, r: float) -> tuple[np.ndarray, np.ndarray]:
        """Gray of frame i's depth points in frames i and j (both (M,), finite)."""
        gi, gj = (bilinear(gray[k], rolling_projection(ds.camera, pts[i], interpolate_poses(
            gt_t, gt_c2w, ts[k] + off / 1000 + rows * r / 1000))) for k in (i, j))
        ok = np.isfinite(gi) & np.isfinite(gj)
        return gi[ok], gj[ok]

    print(f"\ncolour timing ({len(pairs)} pairs, depth at {1000 * depth_offset:+.0f} ms): "
          "mean |gray_i - gray_j| over frame i's depth points")
    best = (np.inf, 0.0, 0.0)
    for off in offsets_ms:
        line = []
        for r in readouts_ms:
            e = float(np.mean([np.mean(np.abs(a - b)) for a, b in
                               (samples(i, j, off, r) for i, j in pairs)]))
            best = min(best, (e, off, r))
            line.append(f"readout {r:.0f} ms: {e:.4f}")
        print(f"colour at {off:+.0f} ms   " + "   ".join(line))
    _, off, r = best
    gains, e = [], []
    for i, j in pairs:
        a, b = samples(i, j, off, r)
        gains.append(float(a @ b / (a @ a)))
        e.append(np.mean(np.abs(gains[-1] * a - b)))
    dev = np.abs(np.array(gains) - 1)
    print(f"exposure at {off:+.0f} ms, readout {r:.0f} ms: gain between the frames of a pair "
          f"off 1 by {100 * np.median(dev):.1f} % (median), {100 * np.quantile(dev, 0.9):.1f} % "
          f"(90th percentile), {100 * dev.max():.1f} % (most); with the gain divided out "
          f"{np.mean(e):.4f} against {best[0]:.4f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", type=Path, help="a TUM RGB-D folder (rgb.txt, depth.txt, groundtruth.txt)")
    ap.add_argument("--config", default="tum/cpu", help="preset whose camera reads the frames")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--step", type=int, default=4, help="first frames of the pairs: every step-th")
    ap.add_argument("--gaps", type=int, nargs="+", default=[2, 5])
    ap.add_argument("--offsets-ms", type=float, nargs="+", default=[-40, -30, -20, -10, 0, 10, 20])
    ap.add_argument("--colour", action="store_true", help="also time the colour images")
    ap.add_argument("--colour-offsets-ms", type=float, nargs="+", default=[-12, -8, -4, 0, 4])
    ap.add_argument("--readouts-ms", type=float, nargs="+", default=[0, 15, 30, 45])
    args = ap.parse_args()

    from evennicer.config import load_config
    from evennicer.data import open_dataset
    from evennicer.data.io import read_tum_trajectory
    from evennicer.geometry.poses import interpolate_poses

    cfg = load_config(args.config, [f"data.path={args.data}", f"data.num_frames={args.frames}",
                                    "camera.depth_max=null"])
    ds = open_dataset(cfg.camera, cfg.data)
    gt_t, gt_c2w = read_tum_trajectory(args.data / "groundtruth.txt")
    ts = np.asarray(ds.timestamps, dtype=np.float64)
    n = len(ds)
    pairs = [(i, i + g) for i in range(0, n, args.step) for g in args.gaps if i + g < n]
    depth = {k: ds[k].depth for k in sorted({k for p in pairs for k in p})}
    print(f"{args.data}: {n} frames at {ds.camera.width}x{ds.camera.height}, {len(pairs)} pairs")

    def residuals(offset_s: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per pair: frame i's depths (M,) and the residuals dz (M,) within OUTLIER."""
        poses = interpolate_poses(gt_t, gt_c2w, ts + offset_s)
        zs, dzs = [], []
        for i, j in pairs:
            z, dz = pair_residuals(ds.camera, depth[i], depth[j], poses[i], poses[j])
            keep = np.abs(dz) < OUTLIER
            zs.append(z[keep])
            dzs.append(dz[keep])
        return zs, dzs

    best, best_med = 0.0, np.inf
    for off in args.offsets_ms:
        _, dzs = residuals(off / 1000.0)
        med = float(np.median([np.median(np.abs(d)) for d in dzs if len(d)]))
        print(f"ground truth shifted by {off:+.0f} ms: median |dz| {100 * med:.2f} cm")
        if med < best_med:
            best, best_med = off, med
    zs, dzs = residuals(best / 1000.0)
    print(f"\nper band of depth, ground truth shifted by {best:+.0f} ms "
          "(median over pairs of the pair's median; pairs with >= 200 pixels in the band):")
    print("band [m]   pairs   |dz| [cm]   dz [cm]   |dz| / z^2 [cm/m^2]")
    for lo, hi in zip(BANDS[:-1], BANDS[1:]):
        per = [(np.median(np.abs(d[(z >= lo) & (z < hi)])), np.median(d[(z >= lo) & (z < hi)]))
               for z, d in zip(zs, dzs) if ((z >= lo) & (z < hi)).sum() >= 200]
        if not per:
            continue
        a = np.array(per)
        mid = 0.5 * (lo + hi)
        print(f"{lo:.1f}-{hi:.1f}   {len(a):5d}   {100 * np.median(a[:, 0]):9.2f}   "
              f"{100 * np.median(a[:, 1]):7.2f}   {100 * np.median(a[:, 0]) / mid ** 2:8.2f}")
    if args.colour:
        colour_timing(ds, gt_t, gt_c2w, best / 1000.0, args.colour_offsets_ms, args.readouts_ms,
                      args.step)


if __name__ == "__main__":
    main()
