"""The fused decoder MLP against the unfused one of an earlier commit, on one tracking iteration.

Maps frame 0 of a synthetic scene at its GT pose (the CPU config ``synthetic/nice``), then times
one 200-pixel tracking iteration (render at 16 + 8 samples, pruned, NICE loss, backward to the
pose) on frame 1 with ``MLP.forward`` of this tree and with ``MLP.forward`` read from ``--rev``
(``git show REV:src/evennicer/slam/model/decoders.py``), alternating, and prints per round the
minimum wall time of ``--iters`` iterations of each, and both losses (they agree to rounding).

    python benchmarks/mlp_fusion_ab.py --scene /tmp/exp/room0 --threads 1 --rev 6aeb992
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import time
import types
from pathlib import Path

import numpy as np
import torch


def old_mlp_class(rev: str):
    """The ``MLP`` class of ``rev``'s decoders.py (its relative imports made absolute)."""
    src = subprocess.run(["git", "show", f"{rev}:src/evennicer/slam/model/decoders.py"],
                         capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1]).stdout
    src = src.replace("from ...", "from evennicer.").replace("from ..", "from evennicer.slam.")
    mod = types.ModuleType("decoders_old")
    exec(compile(src, f"{rev}:decoders.py", "exec"), mod.__dict__)  # noqa: S102 - our own file
    return mod.MLP


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", required=True, help="synthetic dataset dir (evennicer synth)")
    ap.add_argument("--rev", default="6aeb992", help="commit with the unfused MLP")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--iters", type=int, default=15)
    args = ap.parse_args()

    from evennicer.config import load_config
    from evennicer.data import SparseRGBD, open_dataset
    from evennicer.slam.mapper import Mapper
    from evennicer.slam.model import SceneModel
    from evennicer.slam.model import decoders as dec
    from evennicer.slam.system import make_model, resolve_bound
    from evennicer.slam.tracker import Tracker

    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, threads {args.threads}, loadavg {os.getloadavg()}")
    cfg = load_config("synthetic/nice", [f"data.path={args.scene}", "mapping.iters_first=300"])
    ds = open_dataset(cfg.camera, cfg.data)
    dev = torch.device("cpu")
    model = make_model(SceneModel, cfg, resolve_bound(cfg, ds, SparseRGBD(ds, 1))[0], dev)
    f0, f1 = ds[0], ds[1]
    Mapper(cfg.mapping, cfg.decoders, cfg.rendering, ds.camera, dev).map_frame(
        model, f0.rgb, f0.depth, f0.c2w, [], first=True)
    c2w = torch.as_tensor(np.asarray(f1.c2w), dtype=torch.float32)
    rcfg = dataclasses.replace(cfg.rendering, n_samples=16, n_surface=8)
    tcfg = dataclasses.replace(cfg.tracking, pixels=200)
    fused, unfused = dec.MLP.forward, old_mlp_class(args.rev)
    variants = {"fused": fused,
                f"unfused ({args.rev})": lambda self, p, c, emb=None: unfused.forward(self, p, c, emb)}
    dec.MLP.feature_terms = unfused.feature_terms  # the unfused forward calls it
    times: dict[str, list[float]] = {k: [] for k in variants}
    with model.frozen():
        for r in range(args.rounds):
            for name, fwd in variants.items():
                dec.MLP.forward = fwd
                fn = Tracker(tcfg, rcfg, ds.camera, dev).rgbd_loss_fn(model, f1.rgb, f1.depth)
                best, loss = float("inf"), float("nan")
                for i in range(args.iters + 3):
                    pose = c2w.clone().requires_grad_()
                    t0 = time.perf_counter()
                    out = fn(pose)
                    out.loss.backward()
                    if i >= 3:
                        best = min(best, time.perf_counter() - t0)
                    loss = float(out.loss.detach())
                times[name].append(1e3 * best)
                if r == 0:
                    print(f"{name}: loss of the last iteration {loss:.5f}")
    dec.MLP.forward = fused
    for name, t in times.items():
        print(f"{name:>22}: min ms per round " + " ".join(f"{x:.1f}" for x in t))
    print(f"loadavg after {os.getloadavg()}")


if __name__ == "__main__":
    main()
