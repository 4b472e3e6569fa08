"""The tracking loss around the GT pose after the first mapping call (a diagnosis of drift).

Maps frame 0 of a synthetic scene at its GT pose (``synthetic/nice``, first frame 600 iterations,
plus any ``--set``), then for frames 1, 3 and 6 prints the NICE tracking loss (400 fixed pixels)
and the mean |D - D_hat| (cm) at the GT pose moved by -3..3 cm along world x and z, and what 10
tracking iterations from the previous frame's GT pose (and 50 from a 1 cm offset) leave.

    python benchmarks/tracking_landscape.py SCENE_DIR [--set mapping.w_occupancy=0] [--set ...]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from evennicer.config import load_config
    from evennicer.data import open_dataset
    from evennicer.geometry import camera_rays
    from evennicer.slam.losses import tracking_loss
    from evennicer.slam.render import render_rays
    from evennicer.slam.system import SLAM
    from evennicer.slam.tracker import Tracker

    cfg = load_config("synthetic/nice", [f"data.path={args.scene}", "mapping.iters_first=600"] + args.sets)
    print(f"date {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; load {os.getloadavg()}; "
          f"{args.scene}; --set {args.sets}", flush=True)
    ds = open_dataset(cfg.camera, cfg.data)
    slam = SLAM(cfg, ds, torch.device("cpu"))
    slam.process(0)
    model = slam.model
    for t in (1, 3, 6):
        f = ds[t]
        h, w = f.depth.shape
        g = torch.Generator().manual_seed(t)
        e = min(20, (h - 1) // 2, (w - 1) // 2)
        v = torch.randint(e, h - e, (400,), generator=g)
        u = torch.randint(e, w - e, (400,), generator=g)
        gd = torch.tensor(f.depth, dtype=torch.float32)[v, u]
        gc = torch.tensor(f.rgb, dtype=torch.float32)[v, u]
        parts = []
        with model.frozen(), torch.no_grad():
            for ax in (0, 2):
                vals = []
                for dx in np.arange(-0.03, 0.0301, 0.01):
                    c2w = f.c2w.copy()
                    c2w[ax, 3] += dx
                    pose = torch.tensor(c2w, dtype=torch.float32)
                    o, d = camera_rays(ds.camera, pose, u.float(), v.float())
                    out = render_rays(model, o, d, gd, cfg.rendering, stage="color")
                    lo = tracking_loss(gd, gc, out.depth, out.rgb, out.depth_var, cfg.tracking.w_color, True)
                    vals.append(f"{float(lo.loss):.0f}/{100 * float((out.depth - gd).abs().mean()):.1f}")
                parts.append(f"{'xz'[ax // 2]}: " + " ".join(vals))
        tr = Tracker(cfg.tracking, cfg.rendering, ds.camera, torch.device("cpu"))
        res = tr.track(model, f.rgb, f.depth, ds[t - 1].c2w)
        e0 = np.linalg.norm(ds[t - 1].c2w[:3, 3] - f.c2w[:3, 3])
        e1 = np.linalg.norm(res.c2w[:3, 3] - f.c2w[:3, 3])
        init = f.c2w.copy()
        init[0, 3] += 0.01
        e2 = np.linalg.norm(tr.track(model, f.rgb, f.depth, init, iters=50).c2w[:3, 3] - f.c2w[:3, 3])
        print(f"frame {t}: loss / mean |dD| cm at -3..+3 cm | " + " | ".join(parts))
        print(f"   {cfg.tracking.iters} iterations from frame {t - 1}'s GT pose: {100 * e0:.2f} -> "
              f"{100 * e1:.2f} cm; 50 from +1 cm in x: 1.00 -> {100 * e2:.2f} cm", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
