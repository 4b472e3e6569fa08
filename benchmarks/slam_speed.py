"""SLAM model speed: ms per tracking iteration (200 rays x 48 samples, forward + backward to the
pose, frozen map) and per mapping iteration (1000 rays, colour stage, backward to the grids and
the colour decoder), points/s, for both lookup backends, float32 and bf16 autocast.

Default sizes: Replica room0 bound, grids 0.32 / 0.16 / 0.16 m x 32 channels, NICE decoders.

    python benchmarks/slam_speed.py [--iters 20] [--threads 1,2] [--backends numba,grid_sample]
        [--device cuda]

``--scene DIR`` (a dataset written by ``evennicer synth``) adds the tracker's own iteration on a
real map: frame 0 is mapped at its GT pose (``--map-iters``, the CPU config synthetic/nice) and
one full tracking iteration (200 random pixels, render, NICE loss, backward to the pose) of
``Tracker.rgbd_loss_fn`` is timed on frame 1, with 48 (paper) and 24 (CPU config) samples per
ray, pruning (``rendering.prune_eps``) off, on, and on with its pass screened by the middle
occupancy (``rendering.prune_screen``), float32 and bf16, followed by a breakdown of the
24-sample pruned float32 iteration (pruning pass, differentiable pass, backward, rest) and an
alternating A/B of the screen with what it skipped. The random-map figures above cannot show
pruning: a random decoder is semi-transparent everywhere.

``--event-scene DIR`` (a synthetic dataset with its events, ``evennicer events DIR``) times the
faithful EvenNICER tracking iteration (``synthetic/evennicer_tau5_faithful``: the dense event
loss, GT depth placing the samples) on frame 1, an event-only frame, against frame 0 mapped at
its GT pose: the event term built by the SLAM's own ``build_extra_terms``, its whole
``events.scale`` render (``--event-scale``, default the paper's 0.15: 102x180 at 1200x680) at
32 + 16 samples per ray, pruning off (as the authors') and on (``rendering.prune_eps``), one
loss + backward, then one ``Tracker.track`` of the frame (``tracking.iters`` iterations) with the
event mass ratio it ends on (predicted / target, about 1 when the gain is right).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from evennicer.config.schema import DecodersConfig, GridConfig, RenderingConfig
from evennicer.geometry import PinholeCamera, camera_rays
from evennicer.slam.model import SceneModel, scene_bound
from evennicer.slam.render import render_rays

ROOM0 = [[-2.9, 8.9], [-3.2, 5.5], [-3.5, 3.3]]
FAITHFUL = "synthetic/evennicer_tau5_faithful"  # --event-scene: the faithful EvenNICER preset
SCREEN = RenderingConfig().prune_screen  # the default middle-occupancy screen of the pruning pass
DEV = torch.device("cpu")  # --device


def _sync() -> None:
    """Wait for the device (CUDA runs asynchronously), so that wall times cover the work."""
    if DEV.type == "cuda":
        torch.cuda.synchronize(DEV)


def setup(backend: str):
    gcfg = GridConfig(bound=ROOM0, lookup=backend)
    model = SceneModel(gcfg, DecodersConfig(), scene_bound(gcfg), device=DEV, seed=0)
    cam = PinholeCamera(680, 1200, 600.0, 600.0, 599.5, 339.5)
    c2w = torch.eye(4)
    c2w[:3, 3] = torch.tensor([2.0, 1.0, 0.0])
    return model, cam, c2w.to(DEV)


def rays(cam, n, gen):
    u = torch.randint(0, cam.width, (n,), generator=gen).float()
    v = torch.randint(0, cam.height, (n,), generator=gen).float()
    depth = torch.rand(n, generator=gen) * 3 + 0.5
    return u.to(DEV), v.to(DEV), depth.to(DEV)


def time_it(fn, iters: int) -> tuple[float, float]:
    for _ in range(3):
        fn()
    _sync()
    wall, cpu = [], []
    for _ in range(iters):
        t, c = time.perf_counter(), time.process_time()
        fn()
        _sync()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall) * 1e3, statistics.median(cpu) * 1e3


def bench(backend: str, bf16: bool, iters: int) -> dict:
    model, cam, c2w = setup(backend)
    cfg = RenderingConfig(autocast_bf16=bf16)
    gen = torch.Generator().manual_seed(0)
    u, v, depth = rays(cam, 200, gen)

    def track():
        with model.frozen():
            pose = c2w.clone().requires_grad_()
            o, d = camera_rays(cam, pose, u, v)
            out = render_rays(model, o, d, depth, cfg)
            loss = ((out.depth - depth).abs() / (out.depth_var.detach().sqrt() + 1e-10)).sum() \
                + 0.5 * out.rgb.abs().sum()
            loss.backward()

    um, vm, dm = rays(cam, 1000, gen)
    params = [model.grids[n] for n in ("middle", "fine", "color")] + model.decoder_parameters("color")
    for p in model.decoder_parameters("middle") + model.decoder_parameters("fine"):
        p.requires_grad_(False)

    def mapping():
        for p in params:
            p.grad = None
        o, d = camera_rays(cam, c2w, um, vm)
        out = render_rays(model, o, d, dm, cfg, stage="color")
        loss = (out.depth - dm).abs().sum() + 0.2 * out.rgb.abs().sum()
        loss.backward()

    tw, tc = time_it(track, iters)
    mw, mc = time_it(mapping, max(3, iters // 2))
    return {"track_ms": tw, "track_cpu_ms": tc, "map_ms": mw, "map_cpu_ms": mc,
            "track_pts_s": 200 * 48 / (tw / 1e3), "map_pts_s": 1000 * 48 / (mw / 1e3)}


def bench_lookup(iters: int) -> None:
    """Lookup alone on the fine grid (44x56x74x32): forward + backward to the points (tracking)
    and forward + backward to the grid (mapping), 9600 and 48000 points."""
    from evennicer.slam.model import trilinear

    gen = torch.Generator().manual_seed(0)
    grid = torch.randn(44, 56, 74, 32, generator=gen).to(DEV)
    for n, to_grid in ((9600, False), (48000, True)):
        base = (torch.rand(n // 48, 1, 3, generator=gen) * 1.6 - 0.8
                + torch.rand(1, 48, 3, generator=gen) * 0.2).reshape(-1, 3).to(DEV)
        row = []
        for backend in ("numba", "grid_sample") if DEV.type == "cpu" else ("grid_sample",):
            g = grid.clone().requires_grad_(to_grid)
            p = base.clone().requires_grad_(not to_grid)

            def step(g=g, p=p, backend=backend):
                out = trilinear(g, p, backend)
                out.backward(torch.ones_like(out))

            w, c = time_it(step, iters)
            row.append(f"{backend} {w:6.2f} ms ({c:6.2f} cpu)")
        what = "grid" if to_grid else "points"
        print(f"lookup fwd+bwd to {what:<6} {n:>6} pts: " + " | ".join(row), flush=True)


def bench_tracker_on_map(scene: str, map_iters: int, iters: int, threads: list[int],
                         bf16: list[bool]) -> None:
    import numpy as np

    from evennicer.config import load_config
    from evennicer.data import SparseRGBD, open_dataset
    from evennicer.slam.mapper import Mapper
    from evennicer.slam.system import make_model, resolve_bound

    torch.set_num_threads(max(threads))
    cfg = load_config("synthetic/nice", [f"data.path={scene}", f"mapping.iters_first={map_iters}"])
    ds = open_dataset(cfg.camera, cfg.data)
    dev = DEV
    model = make_model(cfg, resolve_bound(cfg, ds, SparseRGBD(ds, 1))[0], dev)
    f0, f1 = ds[0], ds[1]
    t0 = time.perf_counter()
    Mapper(cfg.mapping, cfg.decoders, cfg.rendering, ds.camera, dev).map_frame(
        model, f0.rgb, f0.depth, f0.c2w, [], first=True)
    print(f"tracking on a real map: {scene}, {ds.camera.width}x{ds.camera.height}, frame 0 mapped "
          f"at GT ({map_iters} iterations, {time.perf_counter() - t0:.0f} s)")
    c2w = torch.as_tensor(np.asarray(f1.c2w), dtype=torch.float32, device=dev)
    frames = [ds[i] for i in range(1, min(len(ds), 6))]
    c2ws = [torch.as_tensor(np.asarray(f.c2w), dtype=torch.float32, device=dev) for f in frames]
    for nt in threads:
        torch.set_num_threads(nt)
        print(f"{nt} threads")
        _time_tracker(model, cfg, ds, f1, c2w, iters, bf16)
        _breakdown(model, cfg, ds, f1, c2w, iters)
        _screen_ab(model, cfg, ds, frames, c2ws, iters)


def bench_faithful_on_map(scene: str, map_iters: int, iters: int, scale: float, threads: int) -> None:
    """The faithful EvenNICER tracking iteration on an event-only frame (see the module docs)."""
    import dataclasses

    import numpy as np

    from evennicer.config import load_config
    from evennicer.data import SparseRGBD, open_dataset
    from evennicer.events.attach import attach_events
    from evennicer.slam.mapper import Mapper
    from evennicer.slam.system import build_extra_terms, make_model, resolve_bound
    from evennicer.slam.tracker import ReferenceFrame, Tracker

    torch.set_num_threads(threads)
    cfg = load_config(FAITHFUL, [f"data.path={scene}", f"mapping.iters_first={map_iters}",
                                 f"events.scale={scale}", "rendering.n_samples=32",
                                 "rendering.n_surface=16"])
    base = attach_events(open_dataset(cfg.camera, cfg.data))
    ds = SparseRGBD(base, cfg.events.rgbd_every)
    if len(ds) < 2 or ds.is_rgbd(1):
        raise SystemExit(f"slam_speed.py: {scene}: --event-scene needs frame 1 event-only (2+ frames)")
    model = make_model(cfg, resolve_bound(cfg, base, ds)[0], DEV)
    f0, f1 = ds[0], ds[1]
    c0, c1 = np.asarray(f0.c2w, dtype=np.float64), np.asarray(f1.c2w, dtype=np.float64)
    t0 = time.perf_counter()
    Mapper(cfg.mapping, cfg.decoders, cfg.rendering, base.camera, DEV).map_frame(
        model, f0.rgb, f0.depth, c0, [], first=True)
    _sync()
    print(f"faithful EvenNICER tracking on a real map: {scene}, {base.camera.width}x"
          f"{base.camera.height}, frame 0 mapped at GT ({map_iters} iterations, "
          f"{time.perf_counter() - t0:.0f} s), {threads} threads")
    ref = ReferenceFrame(0, f0.rgb, f0.depth, c0)
    print(f"{'render':>8} {'samples':>7} {'prune':>6} | {'iter ms':>8} {'(cpu)':>7} | "
          f"{'track s':>7} {'iters':>5} {'ms/iter':>8} {'mass ratio':>10}")
    for prune in sorted({0.0, cfg.rendering.prune_eps}):
        c = dataclasses.replace(cfg, rendering=dataclasses.replace(cfg.rendering, prune_eps=prune))
        (term,) = build_extra_terms(c, model, ds, DEV)
        term.begin_frame(f0, c0, ReferenceFrame(-1, None, None, c0), True, 0)
        term.end_frame(f0, c0)
        n_it = term.iterations(False, c.tracking.iters)
        term.begin_frame(f1, c1, ref, False, n_it)
        pose0 = torch.as_tensor(c1, dtype=torch.float32, device=DEV)
        with model.frozen():
            def step(term=term, pose0=pose0):
                pose = pose0.clone().requires_grad_()
                term.loss(pose, 0).backward()

            w, cpu = time_it(step, iters)
        tracker = Tracker(c.tracking, c.rendering, base.camera, DEV, c.seed)
        _sync()
        t = time.perf_counter()
        res = tracker.track(model, None, None, c1, [term], iters=n_it,
                            lr=term.learning_rate(False, c.tracking.lr),
                            trans_lr_factor=term.trans_lr_factor(False), best_pose=term.best_pose)
        _sync()
        ts = time.perf_counter() - t
        ratio = res.diagnostics.get("event_mass_ratio", float("nan"))
        print(f"{term.h:>4}x{term.w:<3} {c.rendering.n_samples}+{c.rendering.n_surface:<4} "
              f"{prune:>6g} | {w:8.1f} {cpu:7.1f} | {ts:7.2f} {res.iters:>5} "
              f"{1e3 * ts / max(1, res.iters):8.1f} {ratio:10.2f}", flush=True)


def _cpu_row_tracker(cfg, ds, screen: float | None):
    """The tracker of the CPU config's row: 16 + 8 samples, pruned (eps 1e-4), float32, 200 px,
    the pruning pass screened at ``screen`` (None = not screened)."""
    import dataclasses

    from evennicer.slam.tracker import Tracker

    rcfg = dataclasses.replace(cfg.rendering, n_samples=16, n_surface=8, autocast_bf16=False,
                               prune_eps=1e-4, prune_screen=screen)
    return Tracker(dataclasses.replace(cfg.tracking, pixels=200), rcfg, ds.camera, DEV)


def _breakdown(model, cfg, ds, f1, c2w, iters: int) -> None:
    """Where one iteration of the CPU config's row (24 samples, pruned, fp32) goes: the
    gradient-free pruning pass, the differentiable pass over the kept samples, the backward and
    the rest (sampling, compositing, loss); medians over ``iters`` iterations."""
    tr = _cpu_row_tracker(cfg, ds, SCREEN)
    query = model.query
    calls: list[tuple[bool, int, float]] = []

    def timed_query(points, *a, **kw):
        _sync()
        t = time.perf_counter()
        out = query(points, *a, **kw)
        _sync()
        calls.append((points.requires_grad, points.shape[0], time.perf_counter() - t))
        return out

    rows = []
    model.query = timed_query
    try:
        with model.frozen():
            fn = tr.rgbd_loss_fn(model, f1.rgb, f1.depth)
            for i in range(iters + 3):
                calls.clear()
                t0 = time.perf_counter()
                pose = c2w.clone().requires_grad_()
                loss = fn(pose).loss
                _sync()
                t1 = time.perf_counter()
                loss.backward()
                _sync()
                t2 = time.perf_counter()
                prune = sum(c[2] for c in calls if not c[0])
                diff = sum(c[2] for c in calls if c[0])
                kept = sum(c[1] for c in calls if c[0])
                total = sum(c[1] for c in calls if not c[0])
                if i >= 3:
                    rows.append((prune, diff, t2 - t1, t2 - t0, kept, total))
    finally:
        del model.query  # the instance attribute; the class method is back
    m = [statistics.median(r[k] for r in rows) for k in range(6)]
    print(f"  24-sample pruned fp32 row, medians: pruning pass {m[0] * 1e3:.1f} ms "
          f"({m[5]:.0f} samples), differentiable pass {m[1] * 1e3:.1f} ms ({m[4]:.0f} kept), "
          f"backward {m[2] * 1e3:.1f} ms, rest {(m[3] - m[0] - m[1] - m[2]) * 1e3:.1f} ms, "
          f"total {m[3] * 1e3:.1f} ms", flush=True)


def _screen_ab(model, cfg, ds, frames, c2ws, iters: int) -> None:
    """The CPU config's row with ``rendering.prune_screen`` off and at its default, alternating
    every iteration (so both see the same host), on the same pixel draws (two trackers with one
    seed); then what the screen skipped: over 2000 pixels of each of ``frames`` at its GT pose,
    the share of samples whose middle raw occupancy is below the screen, and the largest fine
    raw occupancy among those (alpha = sigmoid(10 raw); the pruning keeps none below -0.92)."""
    import dataclasses

    from evennicer.geometry import camera_rays
    from evennicer.slam.render import ray_box_exit, sample_depths
    from evennicer.slam.tracker import sample_pixels

    f1, c2w = frames[0], c2ws[0]
    fns, times, losses = {}, {}, {}
    with model.frozen():
        for screen in (None, SCREEN):
            tr = _cpu_row_tracker(cfg, ds, screen)
            fns[screen], times[screen], losses[screen] = tr.rgbd_loss_fn(model, f1.rgb, f1.depth), [], []
        for i in range(2 * iters + 4):
            for screen in ((None, SCREEN) if i % 2 == 0 else (SCREEN, None)):
                pose = c2w.clone().requires_grad_()
                t0 = time.perf_counter()
                loss = fns[screen](pose).loss
                loss.backward()
                _sync()
                if i >= 4:
                    times[screen].append(time.perf_counter() - t0)
                losses[screen].append(float(loss.detach()))
        rel = max(abs(a - b) / max(abs(b), 1e-12) for a, b in zip(losses[SCREEN], losses[None]))
        print(f"  24-sample pruned fp32 row, alternating, medians of {2 * iters}: prune_screen off "
              f"{statistics.median(times[None]) * 1e3:.1f} ms, {SCREEN} "
              f"{statistics.median(times[SCREEN]) * 1e3:.1f} ms; largest relative loss difference "
              f"{rel:.1e}", flush=True)
        gen = torch.Generator().manual_seed(0)
        screened = total = 0
        worst = -float("inf")
        rc = dataclasses.replace(cfg.rendering, n_samples=16, n_surface=8)
        for f, pose in zip(frames, c2ws):
            h, w = f.depth.shape
            u, v = sample_pixels(h, w, 2000, cfg.tracking.ignore_edge_h, cfg.tracking.ignore_edge_w, gen)
            d = torch.as_tensor(f.depth, dtype=torch.float32).reshape(-1)[v * w + u].to(DEV)
            o, dd = camera_rays(ds.camera, pose, u.float().to(DEV), v.float().to(DEV))
            z = sample_depths(ray_box_exit(o, dd, model.bound), d, rc)
            pts = (o[:, None] + dd[:, None] * z[..., None]).reshape(-1, 3)
            with torch.no_grad():
                mid, _ = model.query(pts, "middle")
                fine, _ = model.query(pts, "fine")
            below = mid < SCREEN
            screened += int(below.sum())
            total += below.numel()
            if below.any():
                worst = max(worst, float(fine[below].max()))
    print(f"  screened out at {SCREEN}: {100 * screened / total:.1f} % of {total} samples "
          f"({len(frames)} frames at GT), largest fine raw occupancy among them {worst:.2f}", flush=True)


def _time_tracker(model, cfg, ds, f1, c2w, iters: int, bf16: list[bool]) -> None:
    import dataclasses

    from evennicer.slam.tracker import Tracker

    dev = DEV
    print(f"{'samples':>8} {'prune':>6} {'screen':>6} {'mlp':>5} | {'track ms':>8} {'(cpu)':>7}")
    for ns, nsurf in ((32, 16), (16, 8)):
        for prune, screen in ((0.0, None), (1e-4, None), (1e-4, SCREEN)):
            for bf in bf16:
                rcfg = dataclasses.replace(cfg.rendering, n_samples=ns, n_surface=nsurf, autocast_bf16=bf,
                                           prune_eps=prune, prune_screen=screen)
                tcfg = dataclasses.replace(cfg.tracking, pixels=200)
                tr = Tracker(tcfg, rcfg, ds.camera, dev)
                with model.frozen():
                    fn = tr.rgbd_loss_fn(model, f1.rgb, f1.depth)

                    def step(fn=fn):
                        pose = c2w.clone().requires_grad_()
                        fn(pose).loss.backward()

                    w, c = time_it(step, iters)
                print(f"{ns + nsurf:>8} {prune:>6g} {'-' if screen is None else screen:>6} "
                      f"{'bf16' if bf else 'fp32':>5} | {w:8.1f} {c:7.1f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--backends", default="numba,grid_sample")
    ap.add_argument("--bf16", default="0,1", help="0 = float32, 1 = bf16 autocast of the MLPs")
    ap.add_argument("--no-lookup", action="store_true", help="skip the lookup-only figures")
    ap.add_argument("--scene", default=None, help="synthetic dataset dir: time the tracker on a real map")
    ap.add_argument("--map-iters", type=int, default=300, help="first-frame mapping iterations (--scene)")
    ap.add_argument("--event-scene", default=None,
                    help="synthetic dataset dir with events: time the faithful EvenNICER iteration")
    ap.add_argument("--event-scale", type=float, default=0.15,
                    help="events.scale of --event-scene (default 0.15, the paper's s)")
    ap.add_argument("--only-scene", action="store_true", help="only the real-map figures")
    ap.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto (on CUDA the "
                                                    "lookup is grid_sample; numba is CPU-only)")
    args = ap.parse_args()
    global DEV
    from evennicer.device import select_device
    from evennicer.errors import ConfigError

    try:
        DEV = select_device(args.device)
    except ConfigError as e:
        raise SystemExit(f"slam_speed.py: {e}") from None
    backends = args.backends if DEV.type == "cpu" else "grid_sample"
    if DEV.type == "cuda":
        print(f"device {torch.cuda.get_device_name(DEV)}")
    print(f"torch {torch.__version__}, cpu count {os.cpu_count()}, loadavg before "
          f"{tuple(round(x, 2) for x in os.getloadavg())}")
    bf16 = [x == "1" for x in args.bf16.split(",")]
    if args.scene:
        bench_tracker_on_map(args.scene, args.map_iters, args.iters,
                             [int(x) for x in args.threads.split(",")], bf16)
    if args.event_scene:
        bench_faithful_on_map(args.event_scene, args.map_iters, args.iters, args.event_scale,
                              int(args.threads.split(",")[0]))
    if args.only_scene and (args.scene or args.event_scene):
        print(f"loadavg after {tuple(round(x, 2) for x in os.getloadavg())}")
        return
    if not args.no_lookup:
        torch.set_num_threads(int(args.threads.split(",")[0]))
        bench_lookup(args.iters)
    print(f"{'threads':>7} {'backend':>11} {'mlp':>5} | {'track ms':>8} {'(cpu)':>7} {'pts/s':>9} | "
          f"{'map ms':>7} {'(cpu)':>7} {'pts/s':>9}")
    for nt in (int(x) for x in args.threads.split(",")):
        torch.set_num_threads(nt)
        for backend in backends.split(","):
            for bf in bf16:
                r = bench(backend, bf, args.iters)
                print(f"{nt:>7} {backend:>11} {'bf16' if bf else 'fp32':>5} | {r['track_ms']:8.1f} "
                      f"{r['track_cpu_ms']:7.1f} {r['track_pts_s']:9.3g} | {r['map_ms']:7.1f} "
                      f"{r['map_cpu_ms']:7.1f} {r['map_pts_s']:9.3g}", flush=True)
    print(f"loadavg after {tuple(round(x, 2) for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
