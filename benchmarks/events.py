"""Event simulator throughput: 200 frames at 320x180 read from JPEG files, decoded, converted to
log intensity and run through the ESIM simulator (stream mode) and the per-pair mode.

    python benchmarks/events.py [--frames 200] [--width 320] [--height 180] [--png] [--repeat 3]

Prints events/s and pixel-samples/s (frames x H x W per second), decoding included, and a
per-stage breakdown. The sequence is a procedural texture (smoothed noise plus a grating) that
translates and rotates a little each frame, so most pixels see a few threshold crossings per frame.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def make_frames(folder: Path, n: int, w: int, h: int, ext: str, seed: int = 0) -> list[Path]:
    rng = np.random.default_rng(seed)
    big = 2 * max(w, h)
    tex = cv2.GaussianBlur(rng.random((big, big)).astype(np.float32), (0, 0), 2.0)
    tex = (tex - tex.min()) / (tex.max() - tex.min())
    yy, xx = np.mgrid[0:big, 0:big]
    tex = 0.15 + 0.7 * (0.6 * tex + 0.4 * (0.5 + 0.5 * np.sin(xx / 5.0 + yy / 11.0)))
    files = []
    for i in range(n):
        M = cv2.getRotationMatrix2D((big / 2, big / 2), 0.3 * i, 1.0)
        M[:, 2] += (-big / 4 + 1.5 * i % (big / 4), -big / 4 + 0.7 * i % (big / 4))
        g = cv2.warpAffine(tex, M, (big, big), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        g = g[:h, :w]
        rgb = np.stack([g * 0.9, g, g * 1.1], -1).clip(0, 1)
        p = folder / f"frame{i:06d}.{ext}"
        cv2.imwrite(str(p), (rgb[..., ::-1] * 255).round().astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 95])
        files.append(p)
    return files


def run_stream(files, ts, cfg):
    from evennicer.events.esim import EventSimulator
    from evennicer.events.intensity import log_intensity

    t_dec = t_log = t_sim = 0.0
    n_ev = 0
    sim = None
    for i, f in enumerate(files):
        a = time.perf_counter()
        bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        b = time.perf_counter()
        L = log_intensity(rgb, cfg.log_eps)
        c = time.perf_counter()
        if sim is None:
            sim = EventSimulator(cfg, *L.shape)
            sim.init(L, ts[0])
        else:
            n_ev += len(sim.step(L, ts[i]))
        d = time.perf_counter()
        t_dec += b - a
        t_log += c - b
        t_sim += d - c
    return n_ev, t_dec, t_log, t_sim


def run_pairs(files, cfg):
    from evennicer.events.intensity import log_intensity
    from evennicer.events.pairs import pair_counts

    n_ev = 0
    prev = None
    for f in files:
        L = log_intensity(cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB), cfg.log_eps)
        if prev is not None:
            n_ev += int(pair_counts(prev, L, cfg.c_pos, cfg.c_neg, is_log=True).sum())
        prev = L
    return n_ev


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=180)
    ap.add_argument("--png", action="store_true", help="PNG frames instead of JPEG")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(2)
    import numba

    from evennicer.config import SimulatorConfig
    cfg = SimulatorConfig()
    ext = "png" if args.png else "jpg"
    with tempfile.TemporaryDirectory() as tmp:
        files = make_frames(Path(tmp), args.frames, args.width, args.height, ext)
        ts = np.arange(args.frames) / 30.0
        run_stream(files[:3], ts[:3], cfg)  # compile / load the Numba cache
        run_pairs(files[:3], cfg)
        px = args.frames * args.width * args.height
        print(f"event simulator: {args.frames} frames {args.width}x{args.height} ({ext}, decoded each run), "
              f"C={cfg.c_pos}, refractory={cfg.refractory}, serial Numba kernels (numba {numba.__version__})")
        print(f"load average before: {os.getloadavg()}")
        best = None
        cbest = None
        for r in range(args.repeat):
            a, ca = time.perf_counter(), time.process_time()
            n_ev, t_dec, t_log, t_sim = run_stream(files, ts, cfg)
            wall, cpu = time.perf_counter() - a, time.process_time() - ca
            print(f"  stream run {r}: {n_ev} events in {wall:.3f} s wall ({cpu:.3f} s CPU) -> "
                  f"{n_ev / wall / 1e6:.2f} M events/s, {px / wall / 1e6:.1f} M pixel-samples/s "
                  f"(decode {t_dec:.3f} s, log {t_log:.3f} s, simulate {t_sim:.3f} s)")
            best = wall if best is None else min(best, wall)
            cbest = cpu if cbest is None else min(cbest, cpu)
        print(f"STREAM best: {n_ev / best / 1e6:.2f} M events/s, {px / best / 1e6:.1f} M pixel-samples/s "
              f"wall; {n_ev / cbest / 1e6:.2f} M events per CPU-second; "
              f"{n_ev / (args.frames - 1):.0f} events/frame")
        pbest = pcbest = None
        for _ in range(args.repeat):
            a, ca = time.perf_counter(), time.process_time()
            n_p = run_pairs(files, cfg)
            w, c = time.perf_counter() - a, time.process_time() - ca
            pbest = w if pbest is None else min(pbest, w)
            pcbest = c if pcbest is None else min(pcbest, c)
        print(f"PAIRS best: {n_p} events in {pbest:.3f} s -> {n_p / pbest / 1e6:.2f} M events/s, "
              f"{px / pbest / 1e6:.1f} M pixel-samples/s wall; {px / pcbest / 1e6:.1f} M pixel-samples "
              "per CPU-second")
        print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
