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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", type=Path, help="a TUM RGB-D folder (rgb.txt, depth.txt, groundtruth.txt)")
    ap.add_argument("--config", default="tum/cpu", help="preset whose camera reads the frames")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--step", type=int, default=4, help="first frames of the pairs: every step-th")
    ap.add_argument("--gaps", type=int, nargs="+", default=[2, 5])
    ap.add_argument("--offsets-ms", type=float, nargs="+", default=[-40, -30, -20, -10, 0, 10, 20])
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


if __name__ == "__main__":
    main()
