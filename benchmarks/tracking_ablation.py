"""Tracking ablation on short synthetic sequences: geometry decoders and the mapping occupancy loss.

For each scene (room0, office0 at 160x90, 30 frames, every frame RGB-D, ``evennicer synth``) and
each variant, runs ``evennicer run synthetic/nice`` (first frame 600 mapping iterations, no final
colour refinement) and prints the ATE (evo, SE(3) Umeyama, no scale) and the unaligned ATE (frame 0
is the GT pose), with the error every 5 frames.

    python benchmarks/tracking_ablation.py [--out /tmp/evn_ablation] [--variants a,b] [--jobs 2]

Variants (``--set`` overrides on top of synthetic/nice):
  binary     the first bundled decoders (binary occupancy labels), no occupancy loss
             (needs --binary-weights FILE: that file is in git history, commit 06064a5)
  soft       the bundled decoders (soft labels, tau 3 cm), no occupancy loss
  occ30      soft + mapping.w_occupancy=0.2, occupancy_softness=0.03
  occ15      soft + mapping.w_occupancy=0.2, occupancy_softness=0.015 (the CPU default)
  occ10      soft + mapping.w_occupancy=0.2, occupancy_softness=0.01
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

VARIANTS = {
    "binary": ["mapping.w_occupancy=0"],
    "soft": ["mapping.w_occupancy=0"],
    "occ30": ["mapping.w_occupancy=0.2", "mapping.occupancy_softness=0.03"],
    "occ15": ["mapping.w_occupancy=0.2", "mapping.occupancy_softness=0.015"],
    "occ10": ["mapping.w_occupancy=0.2", "mapping.occupancy_softness=0.01"],
}
COMMON = ["mapping.iters_first=600", "mapping.color_refine=false", "output.ckpt_every=1000"]


def evennicer(*args: str, threads: int = 1) -> None:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    subprocess.run([sys.executable, "-m", "evennicer", *args], check=True, env=env)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/evn_ablation")
    ap.add_argument("--scenes", default="room0,office0")
    ap.add_argument("--variants", default="soft,occ30,occ15,occ10")
    ap.add_argument("--binary-weights", default=None, help="decoder file of the 'binary' variant")
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (1 thread each)")
    args = ap.parse_args()
    out = Path(args.out)
    print(f"date {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {os.cpu_count()} cores; "
          f"load {os.getloadavg()}", flush=True)
    scenes = [s for s in args.scenes.split(",") if s]
    for s in scenes:
        if not (out / s / "meta.json").is_file():
            evennicer("synth", s, "--out", str(out / s), "--frames", "30", "--width", "160",
                      "--height", "90", "--quiet", "--force", threads=2)
    jobs = []
    for v in args.variants.split(","):
        if v not in VARIANTS:
            raise SystemExit(f"--variants: unknown {v!r} (one of {', '.join(VARIANTS)})")
        if v == "binary" and not args.binary_weights:
            raise SystemExit("--variants binary needs --binary-weights FILE")
        extra = VARIANTS[v] + ([f"decoders.weights={args.binary_weights}"] if v == "binary" else [])
        for s in scenes:
            jobs.append((s, v, extra))

    def run(job):
        s, v, extra = job
        rd = out / "runs" / f"{s}_{v}"
        sets = [a for kv in [f"data.path={out / s}", *COMMON, *extra] for a in ("--set", kv)]
        t0 = time.time()
        evennicer("run", "synthetic/nice", "--out", str(rd), "--force", "--quiet", *sets)
        return job, rd, time.time() - t0

    from evennicer.eval.ate import ate

    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        for (s, v, _), rd, sec in pool.map(run, jobs):
            z = np.load(rd / "traj.npz")
            a = ate(z["est"], z["gt"])
            u = ate(z["est"], z["gt"], align=False)
            e = np.linalg.norm(z["est"][:, :3, 3] - z["gt"][:, :3, 3], axis=1)
            print(f"{s:8s} {v:7s} ATE {100 * a['rmse']:5.2f} cm  unaligned {100 * u['rmse']:5.2f} cm  "
                  f"({sec:.0f} s)  error every 5 frames [cm]: "
                  + " ".join(f"{100 * x:.1f}" for x in e[::5]), flush=True)
    print(f"load after {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
