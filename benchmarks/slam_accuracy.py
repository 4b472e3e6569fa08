"""SLAM accuracy on a synthetic preset at full frame rate (every frame RGB-D), CPU.

Runs ``evennicer run CONFIG`` on a synthetic scene (generated with ``evennicer synth`` when the
folder is missing), then prints ATE RMSE (evo, SE(3) Umeyama, no scale) and the mesh completion
ratio at 5 cm (``evennicer.eval.mesh``: both meshes culled to the GT frustums, 200k samples, no
ICP; printed twice: frustum culling as NICE-SLAM, and frustum + occlusion as Co-SLAM, which
drops the GT surface no camera saw because furniture hides it).
Targets (issue 6): ATE RMSE <= 2 cm, completion ratio >= 85 %. ``--resume`` continues an
interrupted run from its last checkpoint.

    python benchmarks/slam_accuracy.py --data /tmp/evn_data/room0 --out runs/slam_accuracy
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="data/synthetic/room0", help="synthetic scene folder")
    ap.add_argument("--preset", default="room0")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--config", default="synthetic/nice")
    ap.add_argument("--out", default="runs/slam_accuracy")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--eval-only", action="store_true", help="only evaluate an existing run")
    ap.add_argument("--samples", type=int, default=200000)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(2)
    data, out = Path(args.data), Path(args.out)
    if not (data / "meta.json").is_file():
        print(f"generating {args.preset} ({args.frames} frames) into {data}", flush=True)
        subprocess.run([sys.executable, "-m", "evennicer", "synth", args.preset, "--out", str(data),
                        "--frames", str(args.frames), "--quiet"], check=True)
    print(f"load before: {os.getloadavg()}", flush=True)
    t0 = time.time()
    if not args.eval_only:
        cmd = [sys.executable, "-m", "evennicer", "run", args.config, "--out", str(out),
               "--set", f"data.path={data}", "--quiet"]
        for s in args.overrides:
            cmd += ["--set", s]
        ck = list((out / "ckpt").glob("ckpt_*.pt")) if (out / "ckpt").is_dir() else []
        cmd += ["--resume"] if (args.resume and ck) else ["--force"]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)
    wall = time.time() - t0
    summary = json.loads((out / "summary.json").read_text())
    tr = np.load(out / "traj.npz")

    from evennicer.eval.ate import ate

    res = ate(tr["est"], tr["gt"], None, align=True)
    print(f"status {summary['status']}  frames {summary['frames_processed']}/{summary['frames_total']}"
          f"  seconds {summary['seconds']:.0f} ({summary['seconds_per_frame']:.2f} s/frame), "
          f"this invocation {wall:.0f} s")
    print(f"ATE RMSE (SE(3) Umeyama, no scale): {100 * res['rmse']:.2f} cm  "
          f"(mean {100 * res['mean']:.2f}, max {100 * res['max']:.2f}, n {res['n']})  target <= 2 cm")

    from evennicer.data import SyntheticDataset
    from evennicer.eval.mesh import cull_mesh, load_mesh, mesh_metrics

    cfg_cam = __import__("evennicer.data.replica", fromlist=["read_scene_camera"]).read_scene_camera(data)
    from evennicer.config import DataConfig

    ds = SyntheticDataset(cfg_cam, DataConfig(dataset="synthetic", path=str(data)))
    rec = load_mesh(out / "mesh.ply")
    gt = load_mesh(data / "mesh.ply")
    areas = []
    for cull, tol in (("frustum", None), ("frustum+occlusion (2 cm)", 0.02)):
        gt_c, _, _ = cull_mesh(gt, ds.poses, ds.camera, occlusion_tol=tol)
        rec_c, _, _ = cull_mesh(rec, ds.poses, ds.camera, occlusion_tol=tol)
        areas.append(gt_c.area)
        m = mesh_metrics(rec_c, gt_c, n_samples=args.samples, threshold=0.05)
        print(f"mesh, {cull} culling: GT area {gt_c.area:.1f} m^2, accuracy {m['accuracy_cm']:.2f} cm, "
              f"completion {m['completion_cm']:.2f} cm, completion ratio (5 cm) "
              f"{m['completion_ratio_pct']:.1f} %  target >= 85 %", flush=True)
    print(f"GT surface in some frustum but hidden from every camera: {100 * (1 - areas[1] / areas[0]):.0f} %")
    print(f"load after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
