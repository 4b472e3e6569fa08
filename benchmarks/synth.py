"""Synthetic scenes: rendering frames/s at 320x180 (anti-aliased) and the wall time of a sequence.

    python benchmarks/synth.py [--scene room0] [--renders 40] [--frames 500] [--skip-sequence]

Prints: machine load, scene size, frames/s of ``Scene.render`` (supersample 2, the default, and 1),
the split of its CPU time between ray casting and texturing, and the wall time of ``generate`` for
``--frames`` frames (trajectory, renders, JPEG/PNG writing, mesh and metadata). Target: >= 10
frames/s on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np
import torch

from evennicer.data.synth import build_scene, generate


def _load() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def _fps(scene, poses, k: int) -> tuple[float, float, float]:
    """frames/s (mean, median wall time) and CPU seconds per frame (all threads of this process)."""
    scene.render(poses[0], supersample=k)  # warm-up: ray directions and buffers are cached
    times = []
    c0 = time.process_time()
    for p in poses:
        t0 = time.perf_counter()
        scene.render(p, supersample=k)
        times.append(time.perf_counter() - t0)
    cpu = (time.process_time() - c0) / len(poses)
    times = np.asarray(times)
    return 1.0 / times.mean(), 1.0 / np.median(times), cpu


def _split(scene, poses) -> tuple[float, float]:
    """CPU ms per frame (this thread) of ray setup + Open3D casting and of the texturing kernel,
    running the bands of ``Scene.render`` one after the other on this thread."""
    import open3d.core as o3c

    from evennicer.data.synth.scene import _colour_pixels, _fill_rays

    bands = scene._chunks(scene.camera, 2)
    rgb = np.empty((scene.camera.height * scene.camera.width, 3), np.float32)

    def frame(p) -> tuple[float, float]:
        R, o = p[:3, :3].astype(np.float32), p[:3, 3].astype(np.float32)
        t_cast = t_col = 0.0
        for p0, p1, dirs, buf, _ in bands:
            t0 = time.thread_time()
            _fill_rays(dirs, R, o, buf)
            ans = scene._rc.cast_rays(o3c.Tensor.from_numpy(buf), nthreads=1)
            t, prim = ans["t_hit"].numpy(), ans["primitive_ids"].numpy()
            t1 = time.thread_time()
            m = p1 - p0
            _colour_pixels(o, t, buf, prim, 4, m, 0, m, scene.tri_slot, scene.tri_part, scene._geo,
                           scene._tex, rgb[p0:p1])
            t_cast += t1 - t0
            t_col += time.thread_time() - t1
        return t_cast, t_col

    frame(poses[0])  # warm-up
    times = np.array([frame(p) for p in poses])
    return tuple(1000 * times.mean(0))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="room0")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--renders", type=int, default=40, help="renders timed per setting")
    ap.add_argument("--frames", type=int, default=500, help="frames of the timed sequence")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=180)
    ap.add_argument("--skip-sequence", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(2)
    print(
        f"date {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}; {platform.processor() or 'cpu'}, "
        f"{os.cpu_count()} cores; {_load()}"
    )
    t0 = time.perf_counter()
    scene = build_scene(args.scene, args.seed, frames=args.frames, width=args.width, height=args.height)
    t_build = time.perf_counter() - t0
    print(
        f"scene {args.scene} seed {args.seed}: room {scene.room}, "
        f"{len(scene.spec['primitives'])} primitives, "
        f"{len(scene.triangles)} ray-casting triangles; build + trajectory {t_build:.2f} s"
    )
    idx = np.linspace(0, len(scene.timestamps) - 1, args.renders).round().astype(int)
    poses = scene.pose_at(scene.timestamps[idx])
    for k in (2, 1):
        mean_fps, med_fps, cpu = _fps(scene, poses, k)
        print(
            f"render {args.width}x{args.height} supersample {k} "
            f"({k * k}{'+1' if k % 2 == 0 else ''} rays/px): "
            f"{mean_fps:.1f} frames/s (median {med_fps:.1f}); CPU {1000 * cpu:.0f} ms/frame "
            f"(= {1 / cpu:.1f} frames per CPU-second); {_load()}"
        )
    cast_ms, colour_ms = _split(scene, poses[:10])
    print(
        f"  split (supersample 2, one thread, CPU time): ray casting {cast_ms:.1f} ms, "
        f"texturing {colour_ms:.1f} ms per frame"
    )
    if not args.skip_sequence:
        with tempfile.TemporaryDirectory() as d:
            t0, c0 = time.perf_counter(), time.process_time()
            generate(
                args.scene,
                os.path.join(d, "seq"),
                frames=args.frames,
                width=args.width,
                height=args.height,
                seed=args.seed,
                progress=False,
            )
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(
            f"sequence: {args.frames} frames {args.width}x{args.height} (supersample 2) "
            f"written in {wall:.1f} s "
            f"({args.frames / wall:.1f} frames/s overall; CPU {cpu:.1f} s); {_load()}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
