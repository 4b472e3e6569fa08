"""Event odometry figures (docs/design.md, docs/benchmarks.md "Real data").

    python benchmarks/event_odometry.py offline --data ../shared/data/tum_fr1_rpy_300 \
        --events bench/real-tum/events/fr1_rpy_300/event_images.h5 [--mode rotation|pose]
    python benchmarks/event_odometry.py runs RUN [RUN ...] [--prefix 50 100 150] [--segments 35:60]

``offline``: every RGB-D window of τ frames (the preset's) against its reference frame at the
ground-truth pose, each frame started from the constant-speed guess of the previous estimates
in the window; prints the mean rotation / translation error of the guesses and of the
odometry. ``runs``: for finished run directories, the ATE (SE(3)-aligned RMSE, Umeyama without
scale) over the first n frames, and the mean frame-to-frame rotation error; with ``--segments
A:B ...`` the RMSE over those frames of the whole-run alignment and its mean error split into
horizontal and vertical (TUM's world z is up, the floor's normal).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation


def _err(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(rotation in degrees, translation in cm) between poses a and b (4, 4)."""
    rot = np.degrees(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude())
    return float(rot), float(100 * np.linalg.norm(a[:3, 3] - b[:3, 3]))


def offline(args) -> None:
    from evennicer.config import load_config
    from evennicer.data import open_dataset
    from evennicer.events.attach import attach_events
    from evennicer.events.generators import log_gray
    from evennicer.slam import event_odometry as eo

    torch.set_num_threads(1)
    cfg = load_config(args.config, [f"data.path={args.data}", f"data.num_frames={args.frames}"])
    ds = attach_events(open_dataset(cfg.camera, cfg.data), args.events)
    tau, c = cfg.events.rgbd_every, cfg.events.contrast
    guess_err, odo_err = [], []
    for ref_i in range(0, len(ds) - tau, tau):
        ref = ds[ref_i]
        ref_log = log_gray(torch.as_tensor(ref.rgb, dtype=torch.float32).permute(2, 0, 1)[None])
        acc, est = None, [ref.c2w]
        for k in range(1, tau + 1):
            f = ds[ref_i + k]
            acc = f.events.astype(np.float32) if acc is None else acc + f.events
            init = est[-1] if len(est) < 2 else est[-1] @ np.linalg.inv(est[-2]) @ est[-1]
            levels = eo.build_levels(ds.camera, ref_log[0, 0].numpy(), ref.depth, acc, c,
                                     len(eo.ITERS), torch.device("cpu"))
            est.append(eo.event_odometry(levels, ref.c2w, init, c, eo.ITERS, eo.ROBUST,
                                         rotation_only=args.mode == "rotation"))
            guess_err.append(_err(init, f.c2w))
            odo_err.append(_err(est[-1], f.c2w))
    g, o = np.mean(guess_err, 0), np.mean(odo_err, 0)
    print(f"{args.mode}, {len(odo_err)} frames: guess {g[0]:.2f} deg {g[1]:.2f} cm; "
          f"odometry {o[0]:.2f} deg {o[1]:.2f} cm (median {np.median(np.array(odo_err)[:, 0]):.2f} deg)")


def _tum(path: Path) -> np.ndarray:
    a = np.loadtxt(path, ndmin=2)
    out = np.tile(np.eye(4), (len(a), 1, 1))
    out[:, :3, :3] = Rotation.from_quat(a[:, 4:8]).as_matrix()
    out[:, :3, 3] = a[:, 1:4]
    return out


def _align(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Positions p (n, 3) moved by the SE(3) Umeyama transform that best fits them onto q (n, 3)."""
    mp, mq = p.mean(0), q.mean(0)
    u, _, vt = np.linalg.svd((q - mq).T @ (p - mp))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return (u @ d @ vt @ (p - mp).T).T + mq


def _ate(p: np.ndarray, q: np.ndarray) -> float:
    """SE(3)-aligned RMSE (cm) of positions p onto q, both (n, 3)."""
    return float(100 * np.sqrt(np.mean(np.sum((_align(p, q) - q) ** 2, 1))))


def runs(args) -> None:
    for run in args.run:
        est, gt = _tum(Path(run) / "traj_est.txt"), _tum(Path(run) / "traj_gt.txt")
        n = min(len(est), len(gt))
        ates = " ".join(f"{k}: {_ate(est[:k, :3, 3], gt[:k, :3, 3]):.2f}" for k in args.prefix if k <= n)
        step = [_err(np.linalg.inv(est[i - 1]) @ est[i], np.linalg.inv(gt[i - 1]) @ gt[i])[0]
                for i in range(1, n)]
        print(f"{run}: {n} frames; ATE [cm] over the first n frames {ates}; "
              f"frame-to-frame rotation error {np.mean(step):.2f} deg")
        err = _align(est[:n, :3, 3], gt[:n, :3, 3]) - gt[:n, :3, 3]  # whole-run alignment
        for seg in args.segments:
            a, b = (int(x) for x in seg.split(":"))
            e = err[a:min(b, n)]
            if len(e) == 0:
                continue
            m = e.mean(0)
            print(f"  frames {a}-{b}: RMSE {100 * np.sqrt(np.mean(np.sum(e ** 2, 1))):.1f} cm; mean "
                  f"error {100 * np.linalg.norm(m[:2]):.1f} cm horizontal (world x, y), "
                  f"{100 * abs(m[2]):.1f} cm vertical (z)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    o = sub.add_parser("offline")
    o.add_argument("--data", required=True)
    o.add_argument("--events", required=True)
    o.add_argument("--config", default="tum/cpu_evennicer_tau3")
    o.add_argument("--frames", type=int, default=60)
    o.add_argument("--mode", choices=("rotation", "pose"), default="rotation")
    r = sub.add_parser("runs")
    r.add_argument("run", nargs="+")
    r.add_argument("--prefix", type=int, nargs="+", default=[50, 100, 150, 300])
    r.add_argument("--segments", nargs="*", default=[],
                   help="frame ranges A:B: RMSE and mean error there, of the whole-run alignment")
    args = ap.parse_args()
    offline(args) if args.cmd == "offline" else runs(args)


if __name__ == "__main__":
    main()
