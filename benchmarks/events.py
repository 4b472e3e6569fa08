"""Event simulator throughput: frames read from files, decoded, converted to log intensity and run
through the ESIM simulator (stream mode), then the per-pair mode, on one thread.

    python benchmarks/events.py [--frames 200] [--width 320] [--height 180] [--repeat 3]
                                [--scene room0] [--gray] [--png]

Prints events/s and pixel-samples/s (frames x H x W per second), decoding included, for every run
and the best and median over ``--repeat`` runs, with a per-stage breakdown; then the agreement of
the stream mode with a float32 port of esim.cpp's loop (written here; esim_py is not on PyPI) on
the same log images: event count and the share of pixels with equal per-pixel counts. The frames are a
procedural texture (smoothed noise plus a grating) that translates and rotates a little each frame
(JPEG q95, ``--png`` for PNG), or with ``--scene PRESET`` a synthetic scene rendered by
``evennicer synth`` (before the timing). ``--gray`` stores the frames as 8-bit grayscale PNGs and
decodes them with ``cv2.IMREAD_GRAYSCALE``, as esim_py reads its frames: ``--scene room0 --gray``
is the setting of the esim_py comparison in docs/benchmarks.md (200 frames of room0 at 320x180).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numba as nb
import numpy as np

from evennicer.events.esim import EventSimulator
from evennicer.events.intensity import log_intensity
from evennicer.events.pairs import pair_counts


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


def scene_frames(folder: Path, preset: str, n: int, w: int, h: int) -> list[Path]:
    from evennicer.data.synth import generate

    out = generate(preset, folder / preset, frames=n, width=w, height=h, progress=False)
    return sorted((out / "results").glob("frame*.jpg"))[:n]


def to_gray_png(files: list[Path], folder: Path) -> list[Path]:
    """8-bit grayscale PNG copies (the file's own gray decode, as esim_py would read it)."""
    folder.mkdir()
    out = []
    for i, f in enumerate(files):
        p = folder / f"frame{i:06d}.png"
        cv2.imwrite(str(p), cv2.imread(str(f), cv2.IMREAD_GRAYSCALE))
        out.append(p)
    return out


def read_L(f: Path, gray: bool, eps: float) -> np.ndarray:
    if gray:
        return log_intensity(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), eps)
    return log_intensity(cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB), eps)


def run_stream(files, ts, cfg, gray):
    t_dec = t_sim = 0.0
    n_ev = 0
    sim = None
    for i, f in enumerate(files):
        a = time.perf_counter()
        L = read_L(f, gray, cfg.log_eps)
        b = time.perf_counter()
        if sim is None:
            sim = EventSimulator(cfg, *L.shape)
            sim.init(L, ts[0])
        else:
            n_ev += len(sim.step(L, ts[i]))
        t_dec += b - a
        t_sim += time.perf_counter() - b
    return n_ev, t_dec, t_sim


def run_pairs(files, cfg, gray):
    n_ev = 0
    prev = None
    for f in files:
        L = read_L(f, gray, cfg.log_eps)
        if prev is not None:
            n_ev += int(pair_counts(prev, L, cfg.c_pos, cfg.c_neg, is_log=True).sum())
        prev = L
    return n_ev


@nb.njit(cache=True)
def _esim_cpp_step(last, ref, L, last_ts, t0, t1, cp, cn, refractory, shared, counts):
    """One imageCallback of esim.cpp (rpg_vid2e's esim_py), counting events per pixel: float32
    reference stepped by +-C (a running sum), each crossing kept unless within the refractory
    period of the pixel's last event (``last == 0`` always passes). ``shared``: the first call
    after init, where esim.cpp's last image and reference are one buffer, so the "previous
    sample" moves with every crossing."""
    dt = t1 - t0
    fcp = np.float32(cp)
    fcn = np.float32(cn)
    for i in range(L.shape[0]):
        b = L[i]
        a = last[i]
        if abs(np.float64(np.float32(a - b))) > 1e-6:
            up = b >= a
            step = fcp if up else -fcn
            cross = ref[i]
            while True:
                cross = np.float32(cross + step)
                if (up and a < cross <= b) or ((not up) and b <= cross < a):
                    t = t0 + np.float64(np.float32(cross - a)) * dt / np.float64(np.float32(b - a))
                    if last_ts[i] == 0 or t - last_ts[i] >= refractory:
                        counts[1 if up else 0, i] += 1
                        last_ts[i] = t
                    ref[i] = cross
                    if shared:
                        a = cross
                else:
                    break


def esim_cpp_counts(Ls, ts, cfg) -> np.ndarray:
    """Per-pixel event counts (2, H*W) [neg, pos] of a float32 port of esim.cpp's stream loop
    over the float32 log images Ls (esim_py itself is not on PyPI)."""
    last = np.ascontiguousarray(Ls[0], np.float32).ravel().copy()
    ref = last.copy()
    last_ts = np.zeros(last.size)
    counts = np.zeros((2, last.size), np.int64)
    for k in range(1, len(Ls)):
        L = np.ascontiguousarray(Ls[k], np.float32).ravel()
        _esim_cpp_step(last, ref, L, last_ts, float(ts[k - 1]), float(ts[k]), cfg.c_pos, cfg.c_neg,
                       cfg.refractory, k == 1, counts)
        last = L.copy()
    return counts


def agreement(files, ts, cfg, gray) -> str:
    Ls = [read_L(f, gray, cfg.log_eps) for f in files]
    h, w = Ls[0].shape
    sim = EventSimulator(cfg, h, w)
    sim.init(Ls[0], ts[0])
    ours = np.zeros((2, h, w), np.int64)
    for L, t in zip(Ls[1:], ts[1:]):
        ours += sim.step(L, t).counts()
    port = esim_cpp_counts(Ls, ts, cfg).reshape(2, h, w)
    a, b = int(ours.sum()), int(port.sum())
    equal = 100 * np.mean(np.all(ours == port, 0))
    more = 100 * np.mean(ours.sum(0) > port.sum(0))
    fewer = 100 * np.mean(ours.sum(0) < port.sum(0))
    return (f"VS ESIM.CPP PORT (float32 running sum, same log images): {a} vs {b} events "
            f"({100 * (a - b) / b:+.3f} %); per-pixel counts equal on {equal:.1f} % of pixels; "
            f"more events here on {more:.1f} %, fewer on {fewer:.1f} %")


def timed(fn, repeat):
    """[(result, wall s, CPU s)] of ``repeat`` calls."""
    out = []
    for _ in range(repeat):
        a, ca = time.perf_counter(), time.process_time()
        r = fn()
        out.append((r, time.perf_counter() - a, time.process_time() - ca))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=180)
    ap.add_argument("--scene", default=None, metavar="PRESET",
                    help="frames of a synthetic scene (evennicer synth PRESET) instead of the texture")
    ap.add_argument("--gray", action="store_true",
                    help="8-bit grayscale PNG frames, decoded with cv2.IMREAD_GRAYSCALE (as esim_py)")
    ap.add_argument("--png", action="store_true", help="texture frames as PNG instead of JPEG")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    import numba

    from evennicer.config import SimulatorConfig

    cv2.setNumThreads(1)
    cfg = SimulatorConfig()
    with tempfile.TemporaryDirectory() as tmp:
        if args.scene:
            files = scene_frames(Path(tmp), args.scene, args.frames, args.width, args.height)
            what = f"{args.scene} (evennicer synth), jpg"
        else:
            ext = "png" if args.png else "jpg"
            files = make_frames(Path(tmp), args.frames, args.width, args.height, ext)
            what = f"procedural texture, {ext}"
        if args.gray:
            files = to_gray_png(files, Path(tmp) / "gray")
            what += " -> 8-bit gray png, IMREAD_GRAYSCALE"
        n = len(files)
        ts = np.arange(n) / 30.0
        run_stream(files[:3], ts[:3], cfg, args.gray)  # compile / load the Numba cache
        run_pairs(files[:3], cfg, args.gray)
        px = n * args.width * args.height
        print(f"event simulator: {n} frames {args.width}x{args.height} ({what}, decoded in every run), "
              f"C={cfg.c_pos}, refractory={cfg.refractory}, one thread (numba {numba.__version__}, "
              f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
              f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS')})")
        print(f"load average before: {os.getloadavg()}")
        runs = timed(lambda: run_stream(files, ts, cfg, args.gray), args.repeat)
        n_ev = runs[0][0][0]
        for r, ((_, t_dec, t_sim), wall, cpu) in enumerate(runs):
            print(f"  stream run {r}: {n_ev} events in {wall:.3f} s wall ({cpu:.3f} s CPU) -> "
                  f"{n_ev / wall / 1e6:.2f} M events/s, {px / wall / 1e6:.1f} M pixel-samples/s "
                  f"(decode + log {t_dec:.3f} s, simulate {t_sim:.3f} s)")
        walls = np.array([w for _, w, _ in runs])
        cpus = np.array([c for _, _, c in runs])
        print(f"STREAM events/s with decoding: best {n_ev / walls.min() / 1e6:.2f} M, median "
              f"{n_ev / np.median(walls) / 1e6:.2f} M (wall); best {n_ev / cpus.min() / 1e6:.2f} M, "
              f"median {n_ev / np.median(cpus) / 1e6:.2f} M per CPU-second; "
              f"{n_ev / max(1, n - 1):.0f} events/frame")
        pruns = timed(lambda: run_pairs(files, cfg, args.gray), args.repeat)
        n_p = pruns[0][0]
        pw = np.array([w for _, w, _ in pruns])
        print(f"PAIRS: {n_p} events; best {pw.min():.3f} s -> {n_p / pw.min() / 1e6:.2f} M events/s, "
              f"{px / pw.min() / 1e6:.1f} M pixel-samples/s wall; median {n_p / np.median(pw) / 1e6:.2f} M "
              "events/s")
        print(agreement(files, ts, cfg, args.gray))
        print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
