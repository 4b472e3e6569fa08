"""Event-Net benchmark: prediction quality on a held-out synthetic scene, and CPU speed.

Quality, at the SLAM event scale (default 0.15: inputs area-mean, targets area-sum down-sampled)
and frame gaps 1..5, for the shipped U-Net (or --weights), the analytic model and "predict
zero": MSE of the counts, and the Pearson correlation of the Gaussian-blurred (9x9, sigma 1.7,
as the SLAM event loss) predicted and ground-truth event images, averaged over pairs. Two input
conditions for the current image: "clean" (area-mean of the frame, like the reference image)
and "render-like" (bilinear point samples at the low-resolution pixel centres, what a renderer
casting one ray per pixel sees).

Speed: forward + backward (gradient to the current image, parameters frozen) at 27x48, 45x80 and
102x180, batch 1, median of --reps runs.

  python benchmarks/eventnet.py --scene /tmp/h5data/room2 [--weights W.pt] [--pairs 40]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from evennicer.config.schema import EventsConfig
from evennicer.events.generators import AnalyticEventGenerator, build_generator, load_unet
from evennicer.events.images import gaussian_blur
from evennicer.events.train import prepare_scene


def corr(a: torch.Tensor, b: torch.Tensor) -> float:
    """Pearson correlation of two (2, h, w) images (0 when one is constant)."""
    a, b = a.flatten().double(), b.flatten().double()
    a, b = a - a.mean(), b - b.mean()
    den = (a.norm() * b.norm()).item()
    return float((a @ b).item() / den) if den > 0 else 0.0


@torch.no_grad()
def quality(models: dict, scene, pairs: int, tau_max: int, point: bool) -> dict:
    res: dict = {}
    n = len(scene)
    for g in range(1, tau_max + 1):
        ks = torch.linspace(0, n - 1 - g, min(pairs, n - g)).round().long().unique().tolist()
        for name, f in models.items():
            mse, cs = [], []
            for k in ks:
                ref = scene.imgs[k][None]
                cur = (scene.imgs_point if point else scene.imgs)[k + g][None]
                tgt = (scene.cum[k + g] - scene.cum[k])[None]
                pred = torch.zeros_like(tgt) if f is None else f(ref, cur)
                mse.append(torch.mean((pred - tgt) ** 2).item())
                cs.append(corr(gaussian_blur(pred, 9, 1.7), gaussian_blur(tgt, 9, 1.7)))
            res[(name, g)] = (statistics.fmean(mse), statistics.fmean(cs))
    return res


def timing(gen, hw, reps: int) -> float:
    ref = torch.rand(1, 3, *hw)
    ts = []
    for i in range(reps + 2):
        cur = torch.rand(1, 3, *hw, requires_grad=True)
        t = time.perf_counter()
        gen(ref, cur).square().sum().backward()
        if i >= 2:
            ts.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", required=True, help="synthetic scene NOT used in training")
    ap.add_argument("--weights", default=None, help="U-Net weights (default: the shipped file)")
    ap.add_argument("--scale", type=float, default=0.15)
    ap.add_argument("--tau-max", type=int, default=5)
    ap.add_argument("--pairs", type=int, default=40, help="pairs per gap")
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"load before: {os.getloadavg()}  threads: {args.threads}")

    cfg = EventsConfig(generator="unet", weights=args.weights, scale=args.scale)
    unet = build_generator(cfg, "cpu") if args.weights is None else \
        load_unet(args.weights).eval().requires_grad_(False)
    ana = build_generator(EventsConfig(generator="analytic", contrast=0.1, scale=args.scale), "cpu")
    ana1 = AnalyticEventGenerator(contrast=0.1, gain=1.0)
    models = {"unet": unet, "analytic": ana, "analytic_g1": ana1, "zero": None}
    scene = prepare_scene(args.scene, args.scale)
    h, w = scene.imgs.shape[-2:]
    print(f"scene {scene.name}: {len(scene)} frames, events from {scene.source}, "
          f"{scene.full_size[1]}x{scene.full_size[0]} -> {w}x{h}; U-Net base {unet.base}, "
          f"{unet.heads} head(s), out_scale {unet.out_scale:.2f}; analytic gain {ana.gain:.2f} "
          f"(area factor; analytic_g1: gain 1, per-pixel counts)")
    for point in (False, True):
        cond = "render-like (point-sampled) current image" if point else "clean (area-mean) current image"
        res = quality(models, scene, args.pairs, args.tau_max, point)
        print(f"\n{cond}: MSE (counts^2) | corr of blurred (9x9, sigma 1.7)")
        print(f"{'gap':>4} " + " ".join(f"{m + ' MSE':>16} {m + ' corr':>16}" for m in models))
        for g in range(1, args.tau_max + 1):
            print(f"{g:>4} " + " ".join(f"{res[(m, g)][0]:>16.2f} {res[(m, g)][1]:>16.3f}" for m in models))
        print(f"{'all':>4} " + " ".join(
            f"{statistics.fmean(res[(m, g)][0] for g in range(1, args.tau_max + 1)):>16.2f} "
            f"{statistics.fmean(res[(m, g)][1] for g in range(1, args.tau_max + 1)):>16.3f}" for m in models))

    print("\nforward+backward ms (batch 1, grad to cur, median of", args.reps, "runs)")
    print(f"{'size':>8} {'unet':>10} {'analytic':>10}")
    for hw in ((27, 48), (45, 80), (102, 180)):
        tu, ta = timing(unet, hw, args.reps), timing(ana, hw, args.reps)
        print(f"{hw[0]:>3}x{hw[1]:<4} {tu:>10.2f} {ta:>10.3f}")
    print(f"load after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
